# Six vehicles take off and the general swarm_goto policy (MAPPO, one policy for any swarm size) flies each to
# its own goal over MAVLink through the cooperative planner; then they land.
# Run against `swarm sim --vehicles 6`:  swarm fly missions/swarm_goto_random.yaml
name: swarm-goto-random
vehicles: 6
on_failure: land_that_one
steps:
  - wait_ready: {}
  - arm: {}
  - takeoff: {alt: 1.5}
  - run_policy:
      task: swarm_goto
      checkpoint: ../rl_agents/policies/swarm_goto.pt
      goals: {1: [2.1, 1.4, 1.6], 2: [-1.8, 2.2, 1.2], 3: [0.3, -2.4, 1.8], 4: [-2.5, -1.1, 1.4],
              5: [1.2, -0.6, 1.2], 6: [-0.4, 0.9, 1.9]}
      timeout: 60
  - land: {}
