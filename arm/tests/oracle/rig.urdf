<?xml version="1.0"?>
<!-- A test rig for the dynamics oracle (arm/tests/oracle.rs): every kind
     of joint the chain takes (revolute, prismatic on a tilted axis,
     continuous, fixed with mass between moving joints and hanging off the
     path), turned origins and inertials, and off-diagonal inertia. -->
<robot name="rig">
  <link name="ground"/>
  <link name="column">
    <inertial><origin xyz="0.01 -0.02 0.3" rpy="0.1 0.2 0.3"/><mass value="4.0"/>
      <inertia ixx="0.12" ixy="0.01" ixz="-0.02" iyy="0.11" iyz="0.015" izz="0.05"/></inertial>
  </link>
  <joint name="swivel" type="revolute">
    <parent link="ground"/><child link="column"/>
    <origin xyz="0 0 0.1" rpy="0 0 0.4"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="80" velocity="2"/>
  </joint>
  <link name="carriage">
    <inertial><origin xyz="0.05 0 0.02" rpy="0 0 0"/><mass value="1.5"/>
      <inertia ixx="0.01" ixy="0.002" ixz="0" iyy="0.02" iyz="-0.001" izz="0.015"/></inertial>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="column"/><child link="carriage"/>
    <origin xyz="0.1 0.0 0.5" rpy="0.3 -0.2 0.1"/><axis xyz="0.2 0.1 1"/>
    <limit lower="-0.2" upper="0.3" effort="200" velocity="0.5"/>
  </joint>
  <link name="bracket">
    <inertial><origin xyz="0 0.03 0" rpy="0 0 0"/><mass value="0.5"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.002"/></inertial>
  </link>
  <joint name="bracket_mount" type="fixed">
    <parent link="carriage"/><child link="bracket"/>
    <origin xyz="0.2 0 0" rpy="0 0.5 0"/>
  </joint>
  <link name="sensor">
    <inertial><origin xyz="0 0 0.01" rpy="0 0 0"/><mass value="0.2"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
  </link>
  <joint name="sensor_mount" type="fixed">
    <parent link="carriage"/><child link="sensor"/>
    <origin xyz="0 -0.05 0.05" rpy="1.0 0 0"/>
  </joint>
  <link name="wheel">
    <inertial><origin xyz="0.02 0.01 0.1" rpy="0.2 0.1 0"/><mass value="0.8"/>
      <inertia ixx="0.004" ixy="0.0005" ixz="0.0002" iyy="0.005" iyz="0" izz="0.003"/></inertial>
  </link>
  <joint name="spin" type="continuous">
    <parent link="bracket"/><child link="wheel"/>
    <origin xyz="0.1 0.05 0" rpy="0 0 -0.3"/><axis xyz="1 0 0"/>
    <limit effort="20" velocity="5"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="0.6"/>
      <inertia ixx="0.003" ixy="0" ixz="0.0001" iyy="0.003" iyz="0" izz="0.001"/></inertial>
  </link>
  <joint name="wrist" type="revolute">
    <parent link="wheel"/><child link="hand"/>
    <origin xyz="0 0 0.2" rpy="0.2 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="20" velocity="3"/>
  </joint>
</robot>
