<?xml version="1.0"?>
<!-- Peg-insertion task: a 120 x 120 x 50 mm block with a 30 x 30 mm square hole through it
     (3 mm clearance each side for the 24 mm peg; the table is the hole's floor), made of
     four boxes. Origin at the hole's centre on the table top; the inertial frame sits at
     the origin too, because PyBullet's base pose (resetBasePositionAndOrientation) is the
     inertial frame. -->
<robot name="peg_hole">
  <material name="hole_colour"><color rgba="0.8 0.3 0.2 1"/></material>
  <link name="peg_hole">
    <contact><lateral_friction value="0.5"/></contact>
    <inertial><origin xyz="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.003" iyy="0.003" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0.0375 0.025"/><geometry><box size="0.12 0.045 0.05"/></geometry>
      <material name="hole_colour"/></visual>
    <collision><origin xyz="0 0.0375 0.025"/><geometry><box size="0.12 0.045 0.05"/></geometry></collision>
    <visual><origin xyz="0 -0.0375 0.025"/><geometry><box size="0.12 0.045 0.05"/></geometry>
      <material name="hole_colour"/></visual>
    <collision><origin xyz="0 -0.0375 0.025"/><geometry><box size="0.12 0.045 0.05"/></geometry></collision>
    <visual><origin xyz="0.0375 0 0.025"/><geometry><box size="0.045 0.03 0.05"/></geometry>
      <material name="hole_colour"/></visual>
    <collision><origin xyz="0.0375 0 0.025"/><geometry><box size="0.045 0.03 0.05"/></geometry></collision>
    <visual><origin xyz="-0.0375 0 0.025"/><geometry><box size="0.045 0.03 0.05"/></geometry>
      <material name="hole_colour"/></visual>
    <collision><origin xyz="-0.0375 0 0.025"/><geometry><box size="0.045 0.03 0.05"/></geometry></collision>
  </link>
</robot>
