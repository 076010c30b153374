<?xml version="1.0"?>
<!-- Crazyflie 2.x class quadrotor. Mass and inertia are set from the model YAML at load (single source of truth). -->
<robot name="crazyflie2x">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-05" ixy="0" ixz="0" iyy="1.4e-05" iyz="0" izz="2.17e-05"/>
    </inertial>
    <visual>
      <geometry><box size="0.03 0.03 0.01"/></geometry>
      <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.0281 0.0281 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0231" length="0.0023"/></geometry>
      <material name="rotor0"><color rgba="0.9 0.2 0.2 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="-0.0281 0.0281 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0231" length="0.0023"/></geometry>
      <material name="rotor1"><color rgba="0.2 0.2 0.9 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="-0.0281 -0.0281 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0231" length="0.0023"/></geometry>
      <material name="rotor2"><color rgba="0.9 0.2 0.2 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="0.0281 -0.0281 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0231" length="0.0023"/></geometry>
      <material name="rotor3"><color rgba="0.2 0.2 0.9 0.6"/></material>
    </visual>
    <collision>
      <geometry><box size="0.09 0.09 0.025"/></geometry>
    </collision>
  </link>
</robot>
