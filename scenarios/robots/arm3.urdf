<?xml version="1.0"?>
<!--
  arm3: a small 3-joint spatial arm (base yaw about z, shoulder pitch and elbow pitch about y).
  Joint zero = arm straight up (end effector at (0, 0, 0.8) m, a singular configuration); yaw about the
  base z axis at height 0.1 m, shoulder 0.1 m above it, upper arm 0.3 m, forearm 0.3 m to the frame "ee".
  Masses: turret 1.0 kg, upper arm 2.0 kg, forearm 1.2 kg, tool 0.2 kg (merged into the forearm body).
  Limits: yaw [-3.1416, 3.1416], shoulder [-1.5708, 1.5708], elbow [-2.6, 2.6] rad.
  Use with task_axes = [0, 1, 2].

  TASK BOX (world frame, m), for scenarios:
    center      = [0.35, 0.0, 0.30]
    half-widths = [0.08, 0.08, 0.08]
    joint configuration at the center (elbow bent, q3 > 0): q = [0.0, 0.37357261, 1.83784812] rad
    over an 11x11x11 grid of the box (ik from the center configuration): min singular value of J = 0.163 m,
    max = 0.536 m, max condition number 3.29; joints stay within yaw [-0.29, 0.29], shoulder [-0.02, 0.77],
    elbow [1.33, 2.21] rad.  (Half-widths 0.10 m still give min singular value 0.145 m.)
-->
<robot name="arm3">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0075" ixy="0" ixz="0" iyy="0.0075" iyz="0" izz="0.0096"/>
    </inertial>
  </link>

  <!-- base yaw: turret on top of the 0.1 m base column -->
  <joint name="yaw" type="revolute">
    <parent link="base"/>
    <child link="turret"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="40" velocity="3"/>
  </joint>

  <!-- turret: solid cylinder r = 0.05 m, h = 0.1 m, 1.0 kg, slightly off-axis motor -->
  <link name="turret">
    <inertial>
      <origin xyz="0.005 0 0.05" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.001458" ixy="0" ixz="0.00002" iyy="0.001458" iyz="0" izz="0.00125"/>
    </inertial>
  </link>

  <!-- shoulder pitch: q2 > 0 tilts the upper arm from vertical towards +x -->
  <joint name="shoulder" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="40" velocity="3"/>
  </joint>

  <!-- upper arm: tube 0.3 m long, r = 0.04 m, 2.0 kg; principal axes tilted 0.05 rad about y -->
  <link name="upper_arm">
    <inertial>
      <origin xyz="0.004 0.002 0.14" rpy="0 0.05 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0158" ixy="0.0001" ixz="0.0003" iyy="0.0157" iyz="-0.0002" izz="0.0016"/>
    </inertial>
  </link>

  <!-- elbow pitch: q3 > 0 bends the forearm further towards +x -->
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="20" velocity="3"/>
  </joint>

  <!-- forearm: tube 0.3 m long, r = 0.03 m, 1.2 kg -->
  <link name="forearm">
    <inertial>
      <origin xyz="0.003 -0.001 0.13" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00927" ixy="0.00005" ixz="-0.0002" iyy="0.00925" iyz="0.0001" izz="0.00054"/>
    </inertial>
  </link>

  <!-- end effector at the forearm tip, with a small 0.2 kg tool (sphere r = 0.03 m) -->
  <joint name="ee_joint" type="fixed">
    <parent link="forearm"/>
    <child link="ee"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
  </joint>

  <link name="ee">
    <inertial>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000072" ixy="0" ixz="0" iyy="0.000072" iyz="0" izz="0.000072"/>
    </inertial>
  </link>
</robot>
