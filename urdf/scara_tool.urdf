<?xml version="1.0"?>
<!--
  Sony SCARA, first two links (Li & Cheah, section V), WITHOUT the tool.
  (The file keeps the project's name scara_tool.urdf; the tool is appended at run
  time by rfc.tool.attach_tool, once with the true and once with the nominal offset.)

  Kinematics
    world -(fixed)- base_link -(joint1, revolute z)- link1 -(joint2, revolute z)- link2
          -(fixed)- flange
    joint1 axis at (0, 0, 0.40) m in the world frame.
    l1 = 0.35 m : joint2 axis at x = 0.35 m in the link1 frame.
    l2 = 0.37 m : flange origin at x = 0.37 m in the link2 frame.
    Motion plane: z = 0.40 m. Every link frame (link1, link2, flange) lies in it, so
    the flange position is (l1 c1 + l2 c12, l1 s1 + l2 s12, 0.40) with c12 = cos(q1+q2).
    The flange frame has the orientation of link2: x along the link, z up.
    Both axes are vertical, so gravity (along -z) exerts no joint torque.

  Joint limits
    joint1: q in [-2.6, 2.6] rad, |tau| <= 50 N m, |qdot| <= 3.0 rad/s
    joint2: q in [-2.5, 2.5] rad, |tau| <= 30 N m, |qdot| <= 4.0 rad/s

  Inertial parameters (plausible for a small Sony SCARA; the paper gives none)
    Each arm is modelled as a solid box centred at mid-link (x = l/2 in its link frame),
    principal axes along the link frame. For a box a (x) by b (y) by c (z) of mass m:
      Ixx = m (b^2 + c^2) / 12, Iyy = m (a^2 + c^2) / 12, Izz = m (a^2 + b^2) / 12.
    link1: m = 4 kg, box 0.35 x 0.08 x 0.05 m (about 2860 kg/m^3, cast aluminium)
      Ixx = 4 (0.0064 + 0.0025) / 12 = 0.0029667 kg m^2
      Iyy = 4 (0.1225 + 0.0025) / 12 = 0.0416667 kg m^2
      Izz = 4 (0.1225 + 0.0064) / 12 = 0.0429667 kg m^2
    link2: m = 2 kg, box 0.37 x 0.06 x 0.04 m (about 2250 kg/m^3, ribbed aluminium)
      Ixx = 2 (0.0036 + 0.0016) / 12 = 0.00086667 kg m^2
      Iyy = 2 (0.1369 + 0.0016) / 12 = 0.0230833 kg m^2
      Izz = 2 (0.1369 + 0.0036) / 12 = 0.0234167 kg m^2
    The base and the flange carry no inertial (the base is fixed; the flange is a frame).

  Visual geometry only (no meshes, no collision): cylinders at the joint axes, boxes
  along the links, a thin disc at the flange. The visuals are cosmetic; the boxes
  match the inertial boxes.
-->
<robot name="sony_scara_2link">

  <material name="scara_base_grey">
    <color rgba="0.35 0.35 0.38 1.0"/>
  </material>
  <material name="scara_arm_white">
    <color rgba="0.92 0.92 0.90 1.0"/>
  </material>
  <material name="scara_joint_blue">
    <color rgba="0.15 0.35 0.75 1.0"/>
  </material>
  <material name="scara_flange_dark">
    <color rgba="0.15 0.15 0.15 1.0"/>
  </material>

  <link name="world"/>

  <joint name="base_joint" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <!-- Pedestal from the floor up to just below the motion plane. -->
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.18" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.08" length="0.36"/>
      </geometry>
      <material name="scara_base_grey"/>
    </visual>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0.40" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6" upper="2.6" effort="50.0" velocity="3.0"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0029667" ixy="0" ixz="0" iyy="0.0416667" iyz="0" izz="0.0429667"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.06" length="0.08"/>
      </geometry>
      <material name="scara_joint_blue"/>
    </visual>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.35 0.08 0.05"/>
      </geometry>
      <material name="scara_arm_white"/>
    </visual>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="30.0" velocity="4.0"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.185 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.00086667" ixy="0" ixz="0" iyy="0.0230833" iyz="0" izz="0.0234167"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.05" length="0.07"/>
      </geometry>
      <material name="scara_joint_blue"/>
    </visual>
    <visual>
      <origin xyz="0.185 0 0" rpy="0 0 0"/>
      <geometry>
        <box size="0.37 0.06 0.04"/>
      </geometry>
      <material name="scara_arm_white"/>
    </visual>
  </link>

  <joint name="flange_joint" type="fixed">
    <parent link="link2"/>
    <child link="flange"/>
    <origin xyz="0.37 0 0" rpy="0 0 0"/>
  </joint>

  <!-- The flange: end of the known portion (spec section 2); z = 0.40 m plane. -->
  <link name="flange">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <cylinder radius="0.025" length="0.012"/>
      </geometry>
      <material name="scara_flange_dark"/>
    </visual>
  </link>

</robot>
