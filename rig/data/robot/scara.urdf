<?xml version="1.0"?>
<robot name="scara">
  <link name="base_link">
    <inertial>
      <mass value="20" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0" />
      <geometry>
        <box size="0.25 0.25 0.02" />
      </geometry>
      <material name="rgba_0p25_0p26_0p28_1">
        <color rgba="0.25 0.26 0.28 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0 0 0.2" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.08" length="0.36" />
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
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.085" length="0.09" />
      </geometry>
      <material name="rgba_0p93_0p93_0p9_1">
        <color rgba="0.93 0.93 0.9 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0.2125 0 0" rpy="0 0 0" />
      <geometry>
        <box size="0.425 0.12 0.08" />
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
      <origin xyz="0 0 0.07" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.065" length="0.08" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0.1875 0 0.07" rpy="0 0 0" />
      <geometry>
        <box size="0.375 0.1 0.07" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
      </material>
    </visual>
    <visual>
      <origin xyz="0.375 0 0.09" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.055" length="0.1" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
      </material>
    </visual>
  </link>
  <link name="quill_link">
    <inertial>
      <mass value="1" />
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01" />
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0" />
      <geometry>
        <cylinder radius="0.012" length="0.4" />
      </geometry>
      <material name="rgba_0p75_0p76_0p78_1">
        <color rgba="0.75 0.76 0.78 1" />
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
  <joint name="shoulder" type="revolute">
    <parent link="base_link" />
    <child link="upper_arm" />
    <origin xyz="0 0 0.42" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-1.91986218" upper="1.91986218" effort="100" velocity="3" />
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm" />
    <child link="forearm" />
    <origin xyz="0.425 0 0" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-2.61799388" upper="2.61799388" effort="100" velocity="3" />
  </joint>
  <joint name="quill" type="prismatic">
    <parent link="forearm" />
    <child link="quill_link" />
    <origin xyz="0.375 0 0" rpy="0 0 0" />
    <axis xyz="0 0 -1" />
    <limit lower="0" upper="0.22" effort="100" velocity="0.5" />
  </joint>
  <joint name="wrist_roll" type="revolute">
    <parent link="quill_link" />
    <child link="wrist_link" />
    <origin xyz="0 0 -0.12" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit lower="-6.28318531" upper="6.28318531" effort="100" velocity="6" />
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
