# Vehicle 1 leads along a path the ground station streams to it (position + velocity setpoints at 0.5 m/s); the
# swarm_goto policy keeps vehicles 2-4 in a line 1.5 m behind it (offsets that turn with its direction of
# travel), fed the leader's velocity as their goal velocity; then everyone lands.
# Run against `swarm sim --vehicles 4`:  swarm fly missions/swarm_goto_follow.yaml
name: swarm-goto-follow
vehicles: 4
on_failure: land_that_one
steps:
  - wait_ready: {}
  - arm: {}
  - takeoff: {alt: 1.5}
  - run_policy:
      task: swarm_goto
      checkpoint: ../rl_agents/policies/swarm_goto.pt
      follow: {leader: 1, offset: [-1.5, 0, 0], offset_frame: travel, formation: line, spacing: 1.2,
               path: [[3, 0, 1.5], [3, 3, 1.5], [0, 3, 1.5]], speed: 0.5}
      timeout: 120
  - land: {}
