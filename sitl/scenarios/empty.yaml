# An open field: no obstacles, no wind, ideal sensors.
name: empty
arena: {min: [-50, -50, 0], max: [50, 50, 30]}
home: {lat: 47.397742, lon: 8.545594, alt_m: 488.0}
start: {spacing_m: 1.0}
wind: {steady_m_s: [0, 0, 0], gust_std_m_s: 0.0}
sensor_preset: ideal
