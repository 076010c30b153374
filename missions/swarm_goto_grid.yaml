# Any number of vehicles take off and fly swarm_goto to a grid of slots 1.5 m apart, centred 3 m east and 2 m
# north of the origin, then land. Run against `swarm sim --vehicles N`:  swarm fly missions/swarm_goto_grid.yaml
name: swarm-goto-grid
vehicles: 4
on_failure: land_that_one
steps:
  - wait_ready: {}
  - arm: {}
  - takeoff: {alt: 1.5}
  - run_policy:
      task: swarm_goto
      checkpoint: ../rl_agents/policies/swarm_goto.pt
      goals: {formation: grid, spacing: 1.5, center: [3, 2, 1.5]}
      timeout: 60
  - land: {}
