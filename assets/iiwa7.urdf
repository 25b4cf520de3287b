<?xml version="1.0"?>
<!-- KUKA LBR iiwa 7 R800 for jaxtoss, written from the reference setup facts (shared/reference/setup.md) (the same numbers
     as iiwa7.xml). Serial chain link_0 -> ... -> link_7 -> flange -> tool; the "tool" link is
     the pad face, 0.115 m beyond the flange along its z axis. Collision geometry:
     primitive cylinders along the links and a box pad. Joint acceleration limits have no URDF
     field: see jaxtoss/robot/arm.py (ddq_max, an assumption). -->
<robot name="iiwa7">
  <link name="link_0">
    <inertial>
      <origin xyz="-0.1 0 0.07" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.15"/></geometry>
    </collision>
  </link>
  <joint name="joint_a1" type="revolute">
    <parent link="link_0"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" velocity="1.7104" effort="176"/>
  </joint>
  <link name="link_1">
    <inertial>
      <origin xyz="0 -0.03 0.12" rpy="0 0 0"/>
      <mass value="3.4525"/>
      <inertia ixx="0.02183" ixy="0" ixz="0" iyy="0.007703" iyz="0" izz="0.02083"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.095" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.19"/></geometry>
    </collision>
  </link>
  <joint name="joint_a2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0.19" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" velocity="1.7104" effort="176"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin xyz="0.0003 0.059 0.042" rpy="0 0 0"/>
      <mass value="3.4821"/>
      <inertia ixx="0.02076" ixy="0" ixz="0" iyy="0.02179" iyz="0" izz="0.00779"/>
    </inertial>
    <collision>
      <origin xyz="0 0.105 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.07" length="0.21"/></geometry>
    </collision>
  </link>
  <joint name="joint_a3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0.21 0" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" velocity="1.7453" effort="110"/>
  </joint>
  <link name="link_3">
    <inertial>
      <origin xyz="0 0.03 0.13" rpy="0 0 0"/>
      <mass value="4.05623"/>
      <inertia ixx="0.03204" ixy="0" ixz="0" iyy="0.00972" iyz="0" izz="0.03042"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.095" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.19"/></geometry>
    </collision>
  </link>
  <joint name="joint_a4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.19" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" velocity="2.2689" effort="110"/>
  </joint>
  <link name="link_4">
    <inertial>
      <origin xyz="0 0.067 0.034" rpy="0 0 0"/>
      <mass value="3.4822"/>
      <inertia ixx="0.02178" ixy="0" ixz="0" iyy="0.02075" iyz="0" izz="0.007785"/>
    </inertial>
    <collision>
      <origin xyz="0 0.105 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.065" length="0.21"/></geometry>
    </collision>
  </link>
  <joint name="joint_a5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0.21 0" rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" velocity="2.4435" effort="110"/>
  </joint>
  <link name="link_5">
    <inertial>
      <origin xyz="0.0001 0.021 0.076" rpy="0 0 0"/>
      <mass value="2.1633"/>
      <inertia ixx="0.01287" ixy="0" ixz="0" iyy="0.005708" iyz="0" izz="0.01112"/>
    </inertial>
    <collision>
      <origin xyz="0 0.03035 0.095" rpy="-0.30922544438774713 0 0"/>
      <geometry><cylinder radius="0.06" length="0.19946"/></geometry>
    </collision>
  </link>
  <joint name="joint_a6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0.0607 0.19" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0944" upper="2.0944" velocity="3.1416" effort="40"/>
  </joint>
  <link name="link_6">
    <inertial>
      <origin xyz="0 0.0006 0.0004" rpy="0 0 0"/>
      <mass value="2.3466"/>
      <inertia ixx="0.006509" ixy="0" ixz="0" iyy="0.006259" iyz="0" izz="0.004527"/>
    </inertial>
    <collision>
      <origin xyz="0 0.0405 0.03035" rpy="-0.9276903967994564 0 0"/>
      <geometry><cylinder radius="0.055" length="0.10122"/></geometry>
    </collision>
  </link>
  <joint name="joint_a7" type="revolute">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0 0.081 0.0607" rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543" upper="3.0543" velocity="3.1416" effort="40"/>
  </joint>
  <link name="link_7">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="3.129"/>
      <inertia ixx="0.01464" ixy="0" ixz="0" iyy="0.01465" iyz="0" izz="0.002872"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.045"/></geometry>
    </collision>
  </link>
  <!-- flange: 0.045 m beyond link 7 -->
  <joint name="joint_flange" type="fixed">
    <parent link="link_7"/>
    <child link="flange"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
  <!-- tool: flat pad, 0.2 kg, centre of mass 0.035 m beyond the flange -->
  <joint name="joint_tool" type="fixed">
    <parent link="flange"/>
    <child link="tool"/>
    <origin xyz="0 0 0.115" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0 0 -0.08" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 -0.0075" rpy="0 0 0"/>
      <geometry><box size="0.12 0.12 0.015"/></geometry>
    </collision>
  </link>
</robot>
