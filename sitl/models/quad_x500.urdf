<?xml version="1.0"?>
<!-- Generic 1.5 kg X quadrotor, 450 mm. Mass and inertia are set from the model YAML at load (single source of truth). -->
<robot name="quad_x500">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.029125" ixy="0" ixz="0" iyy="0.029125" iyz="0" izz="0.055225"/>
    </inertial>
    <visual>
      <geometry><box size="0.15 0.15 0.05"/></geometry>
      <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
    </visual>
    <visual>
      <origin xyz="0.1591 0.1591 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.127" length="0.0127"/></geometry>
      <material name="rotor0"><color rgba="0.9 0.2 0.2 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="-0.1591 0.1591 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.127" length="0.0127"/></geometry>
      <material name="rotor1"><color rgba="0.2 0.2 0.9 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="-0.1591 -0.1591 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.127" length="0.0127"/></geometry>
      <material name="rotor2"><color rgba="0.9 0.2 0.2 0.6"/></material>
    </visual>
    <visual>
      <origin xyz="0.1591 -0.1591 0.0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.127" length="0.0127"/></geometry>
      <material name="rotor3"><color rgba="0.2 0.2 0.9 0.6"/></material>
    </visual>
    <collision>
      <geometry><box size="0.55 0.55 0.1"/></geometry>
    </collision>
  </link>
</robot>
