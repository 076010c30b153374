# A multi-drone course like the thesis': vehicles start on the west side (x = -6) and cross a
# field of pillars and boxes to the east side (x = +6).
name: obstacle_course
arena: {min: [-8, -6, 0], max: [8, 6, 4]}
home: {lat: 47.397742, lon: 8.545594, alt_m: 488.0}
obstacles:
  - {type: cylinder, pos: [-2.5, 1.5, 2.0], radius: 0.4, height: 4.0}
  - {type: cylinder, pos: [-2.5, -1.5, 2.0], radius: 0.4, height: 4.0}
  - {type: cylinder, pos: [0.0, 0.0, 2.0], radius: 0.5, height: 4.0}
  - {type: cylinder, pos: [2.5, 2.5, 2.0], radius: 0.4, height: 4.0}
  - {type: cylinder, pos: [2.5, -2.5, 2.0], radius: 0.4, height: 4.0}
  - {type: box, pos: [0.0, 3.5, 1.0], size: [1.0, 1.0, 2.0]}
  - {type: box, pos: [0.0, -3.5, 1.0], size: [1.0, 1.0, 2.0]}
  - {type: sphere, pos: [4.5, 0.0, 1.0], radius: 0.4}
start:
  poses:
    - [-6.0, -1.5, 0.0, 0.0]
    - [-6.0, 1.5, 0.0, 0.0]
    - [-6.0, -4.0, 0.0, 0.0]
    - [-6.0, 4.0, 0.0, 0.0]
  spacing_m: 1.0
wind: {steady_m_s: [0.5, 0.0, 0.0], gust_std_m_s: 0.3, gust_tau_s: 2.0}
sensor_preset: realistic
