<?xml version="1.0"?>
<!-- Heavier, larger 3-DOF slave of the same kinematic form (yaw, pitch, pitch); r = 3. -->
<robot name="device3_slave">
  <link name="base"/>
  <joint name="yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.15" rpy="0 0 0"/><mass value="4.0"/><inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.0162"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="2.0"/><inertia ixx="2e-06" ixy="0" ixz="0" iyy="0.026666666666666672" iyz="0" izz="0.026666666666666672"/></inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0.2 0 0" rpy="0 0 0"/><mass value="1.5"/><inertia ixx="1.5e-06" ixy="0" ixz="0" iyy="0.020000000000000004" iyz="0" izz="0.020000000000000004"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="forearm"/>
    <child link="ee"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
