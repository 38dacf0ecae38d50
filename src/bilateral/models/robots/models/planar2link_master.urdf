<?xml version="1.0"?>
<!-- The paper's master arm (Section 5.1, Table 1): point masses at the link ends, joints about z; gravity along -y is set by the scenario. -->
<robot name="planar2link_master">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="1.0 0 0" rpy="0 0 0"/><mass value="2.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="1.0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
