# One Crazyflie in the 20 x 20 m room with five pillars seeks a source with the shipped source_seek policy over
# MAVLink: it flies on its four horizontal range finders (DISTANCE_SENSOR) and heads where it flies; then lands.
# Run against `swarm sim --scenario room`:  swarm fly missions/source_seek_policy.yaml
name: source-seek-policy
vehicles: 1
steps:
  - wait_ready: {}
  - arm: {}
  - takeoff: {alt: 1.0}
  - run_policy: {task: source_seek, checkpoint: ../rl_agents/policies/source_seek.pt, goals: {1: [6.0, 7.5, 1.0]}, timeout: 120}
  - land: {}
