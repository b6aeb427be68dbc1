<?xml version="1.0"?>
<!-- The first three joints of a PUMA 560, wrist frozen at zero: the link
     data of Armstrong, Khatib and Burdick (1986), "The explicit dynamic
     model and inertial parameters of the PUMA 560 arm", in the modified
     Denavit-Hartenberg frames that Corke's puma560akb uses (Robotics
     Toolbox). Joint i's origin is Rx(alpha_{i-1}) Tx(a_{i-1}) Tz(d_i); each
     inertial is the link's centre of mass and its inertia about it, in
     the link's frame. Link 1's mass is 0 in the data: only its inertia
     about the joint axis is known (Izz = 0.35).

     Not in a URDF: the motor inertias. They are the robot's armature
     (Jm G^2 per joint: 1.1408, 4.7543, 0.8624 kg m^2; robots/puma560-3/
     README.md). The joints are continuous: the paper's simulation has no
     joint limits, and its task takes joint 1 to pi + 2 rad, past the real
     arm's 160 degrees. docs/model.md compares this model with the paper's
     abbreviated closed form, term by term. -->
<robot name="puma560-3">
  <link name="base"/>
  <link name="link1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0.35"/></inertial>
  </link>
  <joint name="waist" type="continuous">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.068 0.006 -0.016" rpy="0 0 0"/><mass value="17.4"/>
      <inertia ixx="0.13" ixy="0" ixz="0" iyy="0.524" iyz="0" izz="0.539"/></inertial>
  </link>
  <joint name="shoulder" type="continuous">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0.2435 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0 -0.070 0.014" rpy="0 0 0"/><mass value="4.8"/>
      <inertia ixx="0.066" ixy="0" ixz="0" iyy="0.0125" iyz="0" izz="0.066"/></inertial>
  </link>
  <joint name="elbow" type="continuous">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.4318 0 -0.0934" rpy="0 0 0"/><axis xyz="0 0 1"/>
  </joint>
  <!-- The wrist, frozen at zero: fixed joints, merged into link 3. -->
  <link name="link4">
    <inertial><origin xyz="0 0 -0.019" rpy="0 0 0"/><mass value="0.82"/>
      <inertia ixx="1.8e-3" ixy="0" ixz="0" iyy="1.8e-3" iyz="0" izz="1.3e-3"/></inertial>
  </link>
  <joint name="wrist_roll" type="fixed">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="-0.0203 -0.4331 0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.34"/>
      <inertia ixx="0.3e-3" ixy="0" ixz="0" iyy="0.3e-3" iyz="0" izz="0.4e-3"/></inertial>
  </link>
  <joint name="wrist_pitch" type="fixed">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0.032" rpy="0 0 0"/><mass value="0.09"/>
      <inertia ixx="0.15e-3" ixy="0" ixz="0" iyy="0.15e-3" iyz="0" izz="0.04e-3"/></inertial>
  </link>
  <joint name="wrist_yaw" type="fixed">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
  </joint>
</robot>
