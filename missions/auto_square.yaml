# One vehicle flies a 1 m square from a QGC WPL 110 file in AUTO, then lands (the last item).
# Run against `swarm sim --vehicles 1`:  swarm fly missions/auto_square.yaml
name: auto-square
vehicles: 1
steps:
  - wait_ready: {}
  - set_mode: {mode: GUIDED}
  - arm: {}
  - auto_mission: {file: square.waypoints, timeout: 120}
