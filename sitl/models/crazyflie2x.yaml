# Crazyflie 2.x, X configuration. Constants: Foerster 2015 system identification (see docs).
name: crazyflie2x
urdf: crazyflie2x.urdf
mass_kg: 0.027
inertia_kg_m2: [1.4e-5, 1.4e-5, 2.17e-5]
arm_length_m: 0.0397
prop_radius_m: 0.0231
kf_n_per_rpm2: 3.16e-10
km_nm_per_rpm2: 7.94e-12
max_rpm: 21700
motor_time_constant_s: 0.03
# Rotor drag: F = -k * sum(rotor speed, rad/s) * v_air (body frame, per axis)
drag_coeff_xy: 9.1785e-7
drag_coeff_z: 10.311e-7
ground_effect_coeff: 11.37
ground_effect_clip_m: 0.02
# Downwash on a vehicle below (gym-pybullet-drones fit): alpha = c1 (r / 4 dz)^2, sigma = c2 dz + c3
downwash_coeffs: [2267.18, 0.16, -0.11]
collision_radius_m: 0.065
crash_speed_m_s: 3.0
rangefinder_max_m: 4.0
battery:
  cells: 1
  capacity_mah: 250
  hover_current_a: 2.0
autopilot_defaults:
  # rotor drag compensation: drag_coeff_xy * sum(hover rotor speed, rad/s) / mass = 0.206 /s
  PSC_VELXY_FF: 0.2
  WPNAV_SPEED: 100
  WPNAV_SPEED_UP: 100
  WPNAV_SPEED_DN: 75
  WPNAV_ACCEL: 200
  LAND_SPEED: 30
  RTL_ALT: 150
  PILOT_TKOFF_ALT: 100
  BATT_CAPACITY: 250
  BATT_LOW_VOLT: 3.5
  BATT_CRT_VOLT: 3.3
