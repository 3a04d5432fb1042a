<?xml version="1.0"?>
<!--
  Crazyflie 2.0 in X configuration with the L-Learning paper's Table 3 parameters (written for this package).

  * base_link: mass 0.027 kg, inertia 1e-5 diag(1.4, 1.4, 2.2) kg m^2 about the centre of mass at the origin.
    PyBullet must load it with URDF_USE_INERTIA_FROM_FILE, or it recomputes the inertia from the collision shape.
  * prop0..prop3 (joint/link indices 0..3): massless rotor frames on an X, arm 0.046 m, so each rotor sits at
    d = 0.046 / sqrt(2) = 0.032526912 m along body x and y (x forward, z up), rotor radius 0.022 m:
      0 front-right (+d, -d), 1 rear-right (-d, -d), 2 rear-left (-d, +d), 3 front-left (+d, +d).
    The environment applies each rotor's thrust on base_link at its rotor's position (read from these joints):
    PyBullet's LINK_FRAME forces on the child links add a spurious torque whenever the body rotates.
  * The rotor constants live in llearn_torchrl/envs/crazyflie.py (CF2X): kf = 3.16e-10 N/rpm^2,
    km = 7.94e-12 N m/rpm^2, max thrust 0.16 N per rotor.
-->
<robot name="cf2x">
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-5" ixy="0.0" ixz="0.0" iyy="1.4e-5" iyz="0.0" izz="2.2e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.03 0.03 0.012"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0.7853981634"/>
      <geometry><box size="0.092 0.005 0.004"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 -0.7853981634"/>
      <geometry><box size="0.092 0.005 0.004"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.068" length="0.02"/></geometry>
    </collision>
  </link>

  <link name="prop0_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.022" length="0.002"/></geometry><material name="red"><color rgba="0.8 0.1 0.1 0.6"/></material></visual>
  </link>
  <joint name="prop0_joint" type="fixed">
    <parent link="base_link"/><child link="prop0_link"/><origin xyz="0.032526912 -0.032526912 0.005" rpy="0 0 0"/>
  </joint>

  <link name="prop1_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.022" length="0.002"/></geometry><material name="blue"><color rgba="0.1 0.1 0.8 0.6"/></material></visual>
  </link>
  <joint name="prop1_joint" type="fixed">
    <parent link="base_link"/><child link="prop1_link"/><origin xyz="-0.032526912 -0.032526912 0.005" rpy="0 0 0"/>
  </joint>

  <link name="prop2_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.022" length="0.002"/></geometry><material name="blue"/></visual>
  </link>
  <joint name="prop2_joint" type="fixed">
    <parent link="base_link"/><child link="prop2_link"/><origin xyz="-0.032526912 0.032526912 0.005" rpy="0 0 0"/>
  </joint>

  <link name="prop3_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.022" length="0.002"/></geometry><material name="red"/></visual>
  </link>
  <joint name="prop3_joint" type="fixed">
    <parent link="base_link"/><child link="prop3_link"/><origin xyz="0.032526912 0.032526912 0.005" rpy="0 0 0"/>
  </joint>
</robot>
