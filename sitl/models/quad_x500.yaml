# Generic 1.5 kg, 450-500 mm X quadrotor (3DR Iris class: 10" props, ~2:1 thrust to weight).
name: quad_x500
urdf: quad_x500.urdf
mass_kg: 1.5
inertia_kg_m2: [0.029125, 0.029125, 0.055225]
arm_length_m: 0.225
prop_radius_m: 0.127
kf_n_per_rpm2: 6.08e-8
km_nm_per_rpm2: 1.0e-9
max_rpm: 11000
motor_time_constant_s: 0.05
drag_coeff_xy: 1.8e-5
drag_coeff_z: 2.0e-5
# Cheeseman & Bennett 1955, T/T_inf = 1 / (1 - (r / 4h)^2) ~ 1 + (r / 4h)^2. (The Crazyflie's 11.37 is a
# fit for its 23 mm props; scaled to 254 mm props it doubles the thrust at the clip height and the
# vehicle floats 10 cm above the ground on landing.)
ground_effect_coeff: 1.0
ground_effect_clip_m: 0.1
downwash_coeffs: [4170.0, 0.3, 0.0]
collision_radius_m: 0.35
crash_speed_m_s: 3.0
rangefinder_max_m: 8.0
battery:
  cells: 4
  capacity_mah: 5000
  hover_current_a: 14.0
autopilot_defaults:
  # rotor drag compensation: drag_coeff_xy * sum(hover rotor speed, rad/s) / mass = 0.039 /s
  PSC_VELXY_FF: 0.04
