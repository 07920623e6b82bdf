<?xml version="1.0"?>
<robot name="sea_arm">
  <!-- Written by sea_plant/urdf.py (sea urdf, plant_node's robot_description) from the arm's parameters. Not in the URDF: the series springs K = [40.0, 30.0] N m/rad between each motor and its link, and gravity g = 9.81 m/s^2 along -z of base_link. -->
  <link name="base_link" />
  <joint name="arm_mount" type="fixed">
    <parent link="base_link" />
    <child link="arm_base" />
    <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0.0 0.0" />
  </joint>
  <link name="arm_base" />
  <joint name="joint1" type="revolute">
    <parent link="arm_base" />
    <child link="link1" />
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0" />
    <axis xyz="0 0 1" />
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="300.0" velocity="100.0" />
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.125 0.0 0.0" rpy="0 0 0" />
      <mass value="2.35" />
      <inertia ixx="0.0" ixy="0" ixz="0" iyy="0.0" iyz="0" izz="0.0" />
    </inertial>
  </link>
  <joint name="motor1" type="continuous">
    <parent link="arm_base" />
    <child link="rotor1" />
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0" />
    <axis xyz="0 0 1" />
    <limit effort="300.0" velocity="100.0" />
  </joint>
  <link name="rotor1">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0" />
      <mass value="0.0" />
      <inertia ixx="0.00925" ixy="0" ixz="0" iyy="0.00925" iyz="0" izz="0.0185" />
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1" />
    <child link="link2" />
    <origin xyz="0.25 0.0 0.0" rpy="0.0 0.0 0.0" />
    <axis xyz="0 0 1" />
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="300.0" velocity="100.0" />
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.125 0.0 0.0" rpy="0 0 0" />
      <mass value="1.53" />
      <inertia ixx="0.0" ixy="0" ixz="0" iyy="0.0" iyz="0" izz="0.0" />
    </inertial>
  </link>
  <joint name="motor2" type="continuous">
    <parent link="link1" />
    <child link="rotor2" />
    <origin xyz="0.25 0.0 0.0" rpy="0.0 0.0 0.0" />
    <axis xyz="0 0 1" />
    <limit effort="300.0" velocity="100.0" />
  </joint>
  <link name="rotor2">
    <inertial>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0" />
      <mass value="0.0" />
      <inertia ixx="0.00925" ixy="0" ixz="0" iyy="0.00925" iyz="0" izz="0.0185" />
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2" />
    <child link="tip" />
    <origin xyz="0.25 0.0 0.0" rpy="0.0 0.0 0.0" />
  </joint>
  <link name="tip" />
</robot>
