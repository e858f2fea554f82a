<?xml version="1.0"?>
<!-- Door task asset: the front of a cabinet, sized and placed as the reference's
     (MiniTouch Opening-v0, cabinet_0004 as that task loads it), built from boxes.
     Frame origin: the hinge axis where it meets the table top. The closed panel lies
     along +y from the hinge, its face looking along -x (towards the robot); the handle is a
     full-height vertical bar on that face near the free edge. The revolute hinge turns
     about +z, so a positive angle swings the free edge towards the robot.
     Links: door_frame (base: the cabinet's carcass behind the panel), door_panel (panel and
     handle bar, one link as in the reference). -->
<robot name="door">
  <material name="frame_grey"><color rgba="0.55 0.55 0.55 1"/></material>
  <material name="panel_wood"><color rgba="0.65 0.45 0.25 1"/></material>

  <link name="door_frame">
    <inertial><origin xyz="0 0 0"/><mass value="0.0"/>
      <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- side walls, top, bottom and back of the carcass, all behind the panel plane -->
    <visual><origin xyz="0.15 -0.021 0.485"/><geometry><box size="0.276 0.018 0.87"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.15 -0.021 0.485"/><geometry><box size="0.276 0.018 0.87"/></geometry></collision>
    <visual><origin xyz="0.15 0.501 0.485"/><geometry><box size="0.276 0.018 0.87"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.15 0.501 0.485"/><geometry><box size="0.276 0.018 0.87"/></geometry></collision>
    <visual><origin xyz="0.15 0.24 0.911"/><geometry><box size="0.276 0.54 0.018"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.15 0.24 0.911"/><geometry><box size="0.276 0.54 0.018"/></geometry></collision>
    <visual><origin xyz="0.15 0.24 0.058"/><geometry><box size="0.276 0.54 0.018"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.15 0.24 0.058"/><geometry><box size="0.276 0.54 0.018"/></geometry></collision>
    <visual><origin xyz="0.279 0.24 0.485"/><geometry><box size="0.018 0.54 0.87"/></geometry>
      <material name="frame_grey"/></visual>
    <collision><origin xyz="0.279 0.24 0.485"/><geometry><box size="0.018 0.54 0.87"/></geometry></collision>
  </link>

  <link name="door_panel">
    <inertial><origin xyz="0 0.236 0.4845"/><mass value="2.64"/>
      <inertia ixx="0.204" iyy="0.153" izz="0.051" ixy="0" ixz="0" iyz="0"/></inertial>
    <!-- panel: 2 cm thick, 49.2 cm wide, 83.5 cm tall, bottom 6.7 cm above the table -->
    <visual><origin xyz="0 0.236 0.4845"/><geometry><box size="0.02 0.492 0.835"/></geometry>
      <material name="panel_wood"/></visual>
    <collision><origin xyz="0 0.236 0.4845"/><geometry><box size="0.02 0.492 0.835"/></geometry></collision>
    <!-- handle bar: 2.7 cm out of the face, 2.4 cm wide, the panel's height -->
    <visual><origin xyz="-0.0235 0.451 0.4845"/><geometry><box size="0.027 0.024 0.835"/></geometry>
      <material name="panel_wood"/></visual>
    <collision><origin xyz="-0.0235 0.451 0.4845"/><geometry><box size="0.027 0.024 0.835"/></geometry></collision>
  </link>

  <joint name="door_hinge" type="revolute">
    <parent link="door_frame"/>
    <child link="door_panel"/>
    <origin xyz="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="1.57" effort="100" velocity="10.0"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>
</robot>
