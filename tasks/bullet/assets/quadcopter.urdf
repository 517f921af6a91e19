<?xml version="1.0"?>
<!-- AscTec Hummingbird quadcopter for o3bench (authored from published properties; not a copy of
     any Bullet-Safety-Gym file). Unscaled: load with globalScaling 2. Inertia tensors below are
     nominal; pybullet recomputes them from the collision shapes unless URDF_USE_INERTIA_FROM_FILE. -->
<robot name="o3bench_quadcopter">
  <link name="base_link">
    <!-- massless-in-effect root frame: the rotors hang off it, the body is fixed to it -->
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1e-6"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial>
  </link>
  <link name="body">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.4"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.24"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.3 0.3 0.17"/></geometry>
      <material name="body_grey"><color rgba="0.35 0.35 0.35 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.3 0.3 0.17"/></geometry></collision>
  </link>
  <joint name="body_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="base_link"/><child link="body"/>
  </joint>
  <link name="rotor_0">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.005"/>
      <inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="4.9e-5"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry>
      <material name="rotor_0_color"><color rgba="0.9 0.2 0.2 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry></collision>
  </link>
  <joint name="rotor_0_joint" type="continuous">
    <origin xyz="0.17 0 0.01" rpy="0 0 0"/><parent link="base_link"/><child link="rotor_0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="rotor_1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.005"/>
      <inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="4.9e-5"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry>
      <material name="rotor_1_color"><color rgba="0.2 0.2 0.9 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry></collision>
  </link>
  <joint name="rotor_1_joint" type="continuous">
    <origin xyz="0 -0.17 0.01" rpy="0 0 0"/><parent link="base_link"/><child link="rotor_1"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="rotor_2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.005"/>
      <inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="4.9e-5"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry>
      <material name="rotor_2_color"><color rgba="0.2 0.2 0.9 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry></collision>
  </link>
  <joint name="rotor_2_joint" type="continuous">
    <origin xyz="-0.17 0 0.01" rpy="0 0 0"/><parent link="base_link"/><child link="rotor_2"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="rotor_3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.005"/>
      <inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="2.5e-5" iyz="0" izz="4.9e-5"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry>
      <material name="rotor_3_color"><color rgba="0.2 0.2 0.9 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.14" length="0.005"/></geometry></collision>
  </link>
  <joint name="rotor_3_joint" type="continuous">
    <origin xyz="0 0.17 0.01" rpy="0 0 0"/><parent link="base_link"/><child link="rotor_3"/>
    <axis xyz="0 0 1"/>
  </joint>
</robot>
