<?xml version="1.0"?>
<!-- Planar 3-link arm, point masses at the link ends, joints about z: redundant for a planar (r = 2) task. -->
<robot name="planar3link">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="1.0 0 0" rpy="0 0 0"/><mass value="3.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0.8 0 0" rpy="0 0 0"/><mass value="2.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0.6 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link3"/>
    <child link="ee"/>
    <origin xyz="0.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
