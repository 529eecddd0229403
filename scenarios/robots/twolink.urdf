<?xml version="1.0"?>
<!--
  The paper's planar two-link arm (Tee, Yan & Li, ICRA 2010, Section IV, equation (45)) as a URDF.

  Two revolute joints about z, so the arm moves in the horizontal x-y plane (gravity along -z does not
  act on the planar motion). Links of length l1 = l2 = 0.3 m; point masses m1 = 1.5 kg and m2 = 1.0 kg at
  the link ends (zero rotational inertia), so the model equals the builtin blfrun.robots.twolink.TwoLink.
  End-effector frame "ee" at the tip of link 2.
  Use with task_axes = [0, 1] (x, y) and uncertain = "masses" (theta_u = [m1, m2]).
-->
<robot name="twolink">
  <link name="base"/>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="100" velocity="20"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="100" velocity="20"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="ee_joint" type="fixed">
    <parent link="link2"/>
    <child link="ee"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
  </joint>

  <link name="ee"/>
</robot>
