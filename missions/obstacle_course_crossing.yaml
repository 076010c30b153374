# Four vehicles cross the obstacle course from west to east, each in its own lane between the pillars
# and boxes, then land. Run against `swarm sim --vehicles 4 --scenario obstacle_course`:
#   swarm fly missions/obstacle_course_crossing.yaml      (add --foxglove to watch it live in Foxglove)
name: obstacle-course-crossing
vehicles: 4
scenario: obstacle_course
on_failure: abort_all
steps:
  - wait_ready: {timeout: 30}
  - arm: {}
  - takeoff: {alt: 1.5}
  - goto: {positions: {1: [-5.0, -0.8, 1.5], 2: [-5.0, 0.8, 1.5], 3: [-5.0, -5.0, 1.5], 4: [-5.0, 5.0, 1.5]}}
  - goto: {positions: {1: [6.0, -0.8, 1.5], 2: [6.0, 0.8, 1.5], 3: [6.0, -5.0, 1.5], 4: [6.0, 5.0, 1.5]}}
  - land: {}
