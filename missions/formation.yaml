# Three vehicles take off, fly to a line, then a circle, hold, and land.
# Run against `swarm sim --vehicles 3`:  swarm fly missions/formation.yaml
name: formation
vehicles: 3
on_failure: abort_all
steps:
  - wait_ready: {timeout: 30}
  - arm: {}
  - takeoff: {alt: 1.5}
  - goto: {formation: line, spacing: 1.5, center: [0, 0, 1.5]}
  - hold: {seconds: 2}
  - goto: {formation: circle, spacing: 1.5, center: [1, 1, 1.5]}
  - velocity: {vel: [0.5, 0.0, 0.0], duration: 3}
  - hold: {seconds: 1}
  - land: {}
