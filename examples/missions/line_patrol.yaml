# Three vehicles take off, form a line, fly a leg together, hold and land. The URLs come from the sim:
#   swarm sim --vehicles 3 --udp-base 0 --tcp-base 0 --ports-file ports.json &
#   swarm fly examples/missions/line_patrol.yaml --ports-file ports.json --log flight.mcap
# examples/test_fly_mission.py runs it against the swarm_sim fixture and asserts on the MCAP log.
name: line-patrol
vehicles: 3
on_failure: abort_all
steps:
  - wait_ready: {timeout: 30}
  - arm: {}
  - takeoff: {alt: 1.5}
  - goto: {formation: line, spacing: 1.5, center: [0, 0, 1.5], tolerance: 0.2}
  - velocity: {vel: [0.5, 0.0, 0.0], duration: 3}
  - hold: {seconds: 1}
  - land: {}
