# Four vehicles take off onto a ring and the trained swap policy (MAPPO) exchanges their places over
# MAVLink through the cooperative planner; then they land.
# Run against `swarm sim --vehicles 4`:  swarm fly missions/swap_policy.yaml
name: swap-policy
vehicles: 4
on_failure: land_that_one
steps:
  - wait_ready: {}
  - arm: {}
  - takeoff: {alt: 1.5}
  - goto: {formation: circle, spacing: 1.9, center: [0, 0, 1.5], tolerance: 0.15}
  - run_policy: {task: swap, checkpoint: ../rl_agents/policies/swap_4.pt, goals: swap, timeout: 60}
  - land: {}
