<?xml version="1.0"?>
<!-- Light 3-DOF desktop haptic device (yaw, then two pitch joints), uniform rods; r = 3 (end-effector position). -->
<robot name="device3_master">
  <link name="base"/>
  <joint name="yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="0.2"/><inertia ixx="0.00016666666666666672" ixy="0" ixz="0" iyy="0.00016666666666666672" iyz="0" izz="8.999999999999999e-05"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0.0675 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="1e-07" ixy="0" ixz="0" iyy="0.00015187500000000002" iyz="0" izz="0.00015187500000000002"/></inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0.135 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="1000" velocity="100"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0.0675 0 0" rpy="0 0 0"/><mass value="0.08"/><inertia ixx="8e-08" ixy="0" ixz="0" iyy="0.00012150000000000001" iyz="0" izz="0.00012150000000000001"/></inertial>
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="forearm"/>
    <child link="ee"/>
    <origin xyz="0.135 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ee"/>
</robot>
