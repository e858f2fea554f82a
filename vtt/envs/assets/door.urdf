<?xml version="1.0"?>
<!-- Door task asset, built from boxes and cylinders.
     Frame origin: the hinge axis where it meets the table top. The closed door lies
     along -y from the hinge, its face looking along -x (towards the robot). The revolute
     hinge turns about -z, so a positive angle swings the free edge towards the robot.
     Links: door_frame (base: plate, hinge post, stop post, lintel), door_panel, door_handle
     (an arm out of the panel carrying a vertical post a hand pointing down can pinch). -->
<robot name="door">
  <material name="frame_grey"><color rgba="0.55 0.55 0.55 1"/></material>
  <material name="panel_wood"><color rgba="0.65 0.45 0.25 1"/></material>
  <material name="handle_dark"><color rgba="0.15 0.15 0.15 1"/></material>

  <link name="door_frame">
    <inertial><origin xyz="0 0 0"/><mass value="5.0"/>
      <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- base plate -->
    <visual><origin xyz="0.02 -0.145 0.005"/><geometry><box size="0.08 0.39 0.01"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.02 -0.145 0.005"/><geometry><box size="0.08 0.39 0.01"/></geometry></collision>
    <!-- hinge post -->
    <visual><origin xyz="0.0 0.03 0.16"/><geometry><box size="0.03 0.03 0.30"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.0 0.03 0.16"/><geometry><box size="0.03 0.03 0.30"/></geometry></collision>
    <!-- stop post, just behind the free edge: the closed door rests against it -->
    <visual><origin xyz="0.03 -0.32 0.16"/><geometry><box size="0.03 0.03 0.30"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.03 -0.32 0.16"/><geometry><box size="0.03 0.03 0.30"/></geometry></collision>
    <!-- lintel, behind the panel plane so a hand over the handle cannot touch it -->
    <visual><origin xyz="0.03 -0.145 0.325"/><geometry><box size="0.03 0.38 0.03"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.03 -0.145 0.325"/><geometry><box size="0.03 0.38 0.03"/></geometry></collision>
  </link>

  <link name="door_panel">
    <inertial><origin xyz="0 -0.15 0.125"/><mass value="1.0"/>
      <inertia ixx="0.01" iyy="0.005" izz="0.008" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 -0.155 0.125"/><geometry><box size="0.02 0.29 0.21"/></geometry>
      <material name="panel_wood"/></visual>
    <collision><origin xyz="0 -0.155 0.125"/><geometry><box size="0.02 0.29 0.21"/></geometry></collision>
  </link>

  <joint name="door_hinge" type="revolute">
    <parent link="door_frame"/>
    <child link="door_panel"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0.0" upper="1.3" effort="100" velocity="2.0"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>

  <link name="door_handle">
    <inertial><origin xyz="-0.05 -0.265 0.17"/><mass value="0.1"/>
      <inertia ixx="0.0001" iyy="0.0001" izz="0.0001" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- arm out of the panel face -->
    <visual><origin xyz="-0.0375 -0.265 0.15"/><geometry><box size="0.055 0.016 0.016"/></geometry>
      <material name="handle_dark"/></visual>
    <collision><origin xyz="-0.0375 -0.265 0.15"/><geometry><box size="0.055 0.016 0.016"/></geometry></collision>
    <!-- vertical post, pinched from above -->
    <visual><origin xyz="-0.07 -0.265 0.195"/><geometry><cylinder radius="0.011" length="0.11"/></geometry>
      <material name="handle_dark"/></visual>
    <collision><origin xyz="-0.07 -0.265 0.195"/><geometry><cylinder radius="0.011" length="0.11"/></geometry></collision>
  </link>

  <joint name="door_handle_fixed" type="fixed">
    <parent link="door_panel"/>
    <child link="door_handle"/>
    <origin xyz="0 0 0"/>
  </joint>
</robot>
