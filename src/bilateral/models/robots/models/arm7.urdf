<?xml version="1.0"?>
<!-- Generic 7-DOF serial arm (z, y, z, y, z, y, z axes), uniform rods along z: redundant for r = 3. -->
<robot name="arm7">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link1">
    <inertial><origin xyz="0 0 0.15" rpy="0 0 0"/><mass value="4.0"/><inertia ixx="0.0325" ixy="0" ixz="0" iyy="0.0325" iyz="0" izz="0.005000000000000001"/></inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0 0 0.15" rpy="0 0 0"/><mass value="3.5"/><inertia ixx="0.028437499999999998" ixy="0" ixz="0" iyy="0.028437499999999998" iyz="0" izz="0.004375"/></inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0 0 0.125" rpy="0 0 0"/><mass value="3.0"/><inertia ixx="0.0175" ixy="0" ixz="0" iyy="0.0175" iyz="0" izz="0.0037500000000000007"/></inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0 0 0.125" rpy="0 0 0"/><mass value="2.5"/><inertia ixx="0.014583333333333334" ixy="0" ixz="0" iyy="0.014583333333333334" iyz="0" izz="0.0031250000000000006"/></inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="2.0"/><inertia ixx="0.007916666666666669" ixy="0" ixz="0" iyy="0.007916666666666669" iyz="0" izz="0.0025000000000000005"/></inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.0014583333333333336" ixy="0" ixz="0" iyy="0.0014583333333333336" iyz="0" izz="0.0012500000000000002"/></inertial>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="link7">
    <inertial><origin xyz="0 0 0.04" rpy="0 0 0"/><mass value="0.5"/><inertia ixx="0.0005791666666666667" ixy="0" ixz="0" iyy="0.0005791666666666667" iyz="0" izz="0.0006250000000000001"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link7"/>
    <child link="ee"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
