<?xml version="1.0"?>
<!-- mvee_arm: a 7-DOF shoulder-elbow-wrist (S-R-S) arm for mvee_avoidance.
     Zero pose: vertical, tool point tool0 at (0, 0, 0.899) m.
     Shoulder (joints 1-2) at z = 0.10, elbow (joints 3-4) at 0.50, spherical wrist (joints 5-7) at 0.80.
     Each moving segment's collision geometry is one capsule: a cylinder plus a sphere at each end.
     These capsule radii are the only place the avoidance takes link radii from
     (mvee_avoidance.core.kinematics reads them from the collision spheres). -->
<robot name="mvee_arm">
  <material name="grey"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="orange"><color rgba="1.0 0.5 0.1 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 -0.025"/>
      <mass value="5.0"/>
      <inertia ixx="0.0135" ixy="0" ixz="0" iyy="0.0135" iyz="0" izz="0.025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.025"/>
      <geometry><cylinder radius="0.1" length="0.05"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.05"/>
      <mass value="4.0"/>
      <inertia ixx="0.00823333" ixy="0" ixz="0" iyy="0.00823333" iyz="0" izz="0.0098"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.07" length="0.1"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.1"/>
      <geometry><sphere radius="0.07"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05"/>
      <geometry><cylinder radius="0.07" length="0.1"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.1"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.2"/>
      <mass value="3.0"/>
      <inertia ixx="0.0427" ixy="0" ixz="0" iyy="0.0427" iyz="0" izz="0.0054"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.2"/>
      <geometry><cylinder radius="0.06" length="0.4"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.4"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.2"/>
      <geometry><cylinder radius="0.06" length="0.4"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.4"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000108" ixy="0" ixz="0" iyy="0.000108" iyz="0" izz="0.000108"/>
    </inertial>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0 0 0.15"/>
      <mass value="2.0"/>
      <inertia ixx="0.01625" ixy="0" ixz="0" iyy="0.01625" iyz="0" izz="0.0025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.15"/>
      <geometry><cylinder radius="0.05" length="0.3"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.3"/>
      <geometry><sphere radius="0.05"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.15"/>
      <geometry><cylinder radius="0.05" length="0.3"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.3"/>
      <geometry><sphere radius="0.05"/></geometry>
    </collision>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000108" ixy="0" ixz="0" iyy="0.000108" iyz="0" izz="0.000108"/>
    </inertial>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000108" ixy="0" ixz="0" iyy="0.000108" iyz="0" izz="0.000108"/>
    </inertial>
  </link>
  <link name="link7">
    <inertial>
      <origin xyz="0 0 0.0495"/>
      <mass value="0.6"/>
      <inertia ixx="0.0007938" ixy="0" ixz="0" iyy="0.0007938" iyz="0" izz="0.0006075"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0495"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
      <material name="orange"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.099"/>
      <geometry><sphere radius="0.045"/></geometry>
      <material name="orange"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0495"/>
      <geometry><cylinder radius="0.045" length="0.099"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.099"/>
      <geometry><sphere radius="0.045"/></geometry>
    </collision>
  </link>
  <link name="tool0">
    <inertial>
      <origin xyz="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="1.71" effort="176"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="1.71" effort="176"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="1.75" effort="110"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="2.27" effort="110"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.967" upper="2.967" velocity="2.44" effort="110"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.094" upper="2.094" velocity="3.14" effort="40"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0 0 0.0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" velocity="3.14" effort="40"/>
    <dynamics damping="0.5" friction="0.0"/>
  </joint>
  <joint name="tool0_joint" type="fixed">
    <parent link="link7"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.099" rpy="0 0 0"/>
  </joint>
</robot>
