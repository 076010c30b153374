# The source-seeking room of the DQN nano-drone report: 20 x 20 m, five cylindrical pillars, walls.
name: room
arena: {min: [-10, -10, 0], max: [10, 10, 3]}
home: {lat: 47.397742, lon: 8.545594, alt_m: 488.0}
obstacles:
  - {type: cylinder, pos: [-5.0, 4.0, 1.5], radius: 0.5, height: 3.0}
  - {type: cylinder, pos: [4.5, 5.5, 1.5], radius: 0.5, height: 3.0}
  - {type: cylinder, pos: [0.0, -1.0, 1.5], radius: 0.5, height: 3.0}
  - {type: cylinder, pos: [-4.0, -5.5, 1.5], radius: 0.5, height: 3.0}
  - {type: cylinder, pos: [5.5, -4.0, 1.5], radius: 0.5, height: 3.0}
  # walls, 0.2 m thick, just outside the arena
  - {type: box, pos: [0.0, 10.1, 1.5], size: [20.4, 0.2, 3.0]}
  - {type: box, pos: [0.0, -10.1, 1.5], size: [20.4, 0.2, 3.0]}
  - {type: box, pos: [10.1, 0.0, 1.5], size: [0.2, 20.0, 3.0]}
  - {type: box, pos: [-10.1, 0.0, 1.5], size: [0.2, 20.0, 3.0]}
start:
  poses:
    - [-8.0, -8.0, 0.0, 0.0]
  spacing_m: 1.0
wind: {steady_m_s: [0, 0, 0], gust_std_m_s: 0.0}
sensor_preset: realistic
