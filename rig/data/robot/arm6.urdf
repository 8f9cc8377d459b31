<?xml version="1.0"?>
<robot name="arm6">
  <link name="base_link">
    <inertial>
      <mass value="30" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0" />
      <geometry>
        <box size="0.3 0.3 0.02" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.09" length="0.1" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
  </link>
  <link name="column">
    <inertial>
      <mass value="12" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.1" length="0.1" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
  </link>
  <link name="upper_arm">
    <inertial>
      <mass value="8" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.57079633 0 0" />
      <geometry>
        <cylinder radius="0.08" length="0.16" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0 0.175" rpy="0 0 0" />
      <geometry>
        <box size="0.09 0.12 0.35" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0 0.35" rpy="1.57079633 0 0" />
      <geometry>
        <cylinder radius="0.065" length="0.14" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
  </link>
  <link name="forearm">
    <inertial>
      <mass value="5" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0.085 0 0" rpy="0 1.57079633 0" />
      <geometry>
        <cylinder radius="0.045" length="0.17" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
      </material>
    </visual>
  </link>
  <link name="wrist_1">
    <inertial>
      <mass value="1.5" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0.09 0 0" rpy="0 1.57079633 0" />
      <geometry>
        <cylinder radius="0.035" length="0.18" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
      </material>
    </visual>
  </link>
  <link name="wrist_2">
    <inertial>
      <mass value="0.8" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="1.57079633 0 0" />
      <geometry>
        <cylinder radius="0.04" length="0.07" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
  </link>
  <link name="wrist_3">
    <inertial>
      <mass value="0.3" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0.06 0 0" rpy="0 1.57079633 0" />
      <geometry>
        <cylinder radius="0.032" length="0.08" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
  </link>
  <link name="wrist_link">
    <inertial>
      <mass value="0.5" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 -0.015" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.03" length="0.03" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0.03 0 -0.005" rpy="0 0 0" />
      <geometry>
        <box size="0.06 0.02 0.01" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0.03 -0.006" rpy="0 0 0" />
      <geometry>
        <box size="0.02 0.03 0.012" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0.045 -0.02" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.006" length="0.02" />
      </geometry>
      <material name="rgba_1_0p95_0p7_1">
        <color rgba="1 0.95 0.7 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0.008 -0.045" rpy="0 0 0" />
      <geometry>
        <box size="0.012 0.02 0.03" />
      </geometry>
      <material name="rgba_0p08_0p08_0p09_1">
        <color rgba="0.08 0.08 0.09 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 -0.008 -0.045" rpy="0 0 0" />
      <geometry>
        <box size="0.012 0.02 0.03" />
      </geometry>
      <material name="rgba_0p08_0p08_0p09_1">
        <color rgba="0.08 0.08 0.09 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0.05 0 -0.015" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.012" length="0.03" />
      </geometry>
      <material name="rgba_0p08_0p08_0p09_1">
        <color rgba="0.08 0.08 0.09 1" />
      </material>
    </visual>
  </link>
  <link name="tool">
    <inertial>
      <mass value="0.01" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
  </link>
  <link name="camera">
    <inertial>
      <mass value="0.01" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
  </link>
  <joint name="waist" type="revolute">
    <parent link="base_link" />
    <child link="column" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-2.96705973" upper="2.96705973" effort="100" velocity="2.5" />
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="column" />
    <child link="upper_arm" />
    <origin xyz="0 0 0.2" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-1.91986218" upper="1.91986218" effort="100" velocity="2.5" />
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm" />
    <child link="forearm" />
    <origin xyz="0 0 0.35" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.61799388" upper="2.61799388" effort="100" velocity="3" />
  </joint>
  <joint name="wrist_roll" type="revolute">
    <parent link="forearm" />
    <child link="wrist_1" />
    <origin xyz="0.17 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-2.96705973" upper="2.96705973" effort="100" velocity="5" />
  </joint>
  <joint name="wrist_pitch" type="revolute">
    <parent link="wrist_1" />
    <child link="wrist_2" />
    <origin xyz="0.18 0 0" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit lower="-2.35619449" upper="2.35619449" effort="100" velocity="5" />
  </joint>
  <joint name="flange_roll" type="revolute">
    <parent link="wrist_2" />
    <child link="wrist_3" />
    <origin xyz="0 0 0" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit lower="-6.28318531" upper="6.28318531" effort="100" velocity="6" />
  </joint>
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3" />
    <child link="wrist_link" />
    <origin xyz="0.1 0 0" rpy="0 -1.57079633 0" />
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="wrist_link" />
    <child link="tool" />
    <origin xyz="0 0 -0.06" rpy="0 0 0" />
  </joint>
  <joint name="camera_joint" type="fixed">
    <parent link="wrist_link" />
    <child link="camera" />
    <origin xyz="0.05 0 -0.03" rpy="3.14159265 0 0" />
  </joint>
</robot>
