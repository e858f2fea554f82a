<?xml version="1.0"?>
<!-- Peg-insertion task: a square peg, 24 mm across and 100 mm long, light enough to ride
     in the Panda's gripper. Origin at the peg's centre. -->
<robot name="peg">
  <link name="peg">
    <contact><lateral_friction value="0.5"/></contact>
    <inertial><origin xyz="0 0 0"/><mass value="0.05"/>
      <inertia ixx="4.4e-5" iyy="4.4e-5" izz="4.8e-6" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><box size="0.024 0.024 0.10"/></geometry>
      <material name="peg_colour"><color rgba="0.2 0.4 0.8 1"/></material></visual>
    <collision><origin xyz="0 0 0"/><geometry><box size="0.024 0.024 0.10"/></geometry></collision>
  </link>
</robot>
