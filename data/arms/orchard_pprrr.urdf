<?xml version="1.0"?>
<!--
  The reference harvesting arm of reachflow (docs/design.md §5): 5 DOF, two prismatic joints (along the
  aisle, +x, and toward the fruit wall, +z), then a planar shoulder–elbow–wrist chain revolving
  about x, the wrist holding the gripper horizontal (θ3 + θ4 + θ5 = 0). This file is the only
  place the arm's numbers live; reachflow reads them with urdf-rs.

  Frames: base_link is the arm frame of the pipeline (x along the aisle, y down, z toward the
  wall). A revolute joint about +x turns +z toward −y: positive θ3 raises link 1.
  Lengths in metres, angles in radians:
    d1 ∈ [0, 1.50], d2 ∈ [0, 0.55], shoulder at (d1, 0.45, 0.35 + d2),
    L1 = 0.42, L2 = 0.38, gripper 0.22 along +z,
    θ3 ∈ [−70°, 80°], θ4 ∈ [−150°, 150°], θ5 ∈ [−120°, 120°].
-->
<robot name="orchard_pprrr">
  <link name="base_link"/>
  <link name="carriage_x"/>
  <link name="carriage_z"/>
  <link name="upper_arm"/>
  <link name="forearm"/>
  <link name="wrist"/>
  <link name="gripper_tip"/>

  <joint name="d1_aisle" type="prismatic">
    <parent link="base_link"/>
    <child link="carriage_x"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0.0" upper="1.5" effort="500" velocity="0.5"/>
  </joint>

  <joint name="d2_reach" type="prismatic">
    <parent link="carriage_x"/>
    <child link="carriage_z"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.0" upper="0.55" effort="300" velocity="0.5"/>
  </joint>

  <joint name="theta3_shoulder" type="revolute">
    <parent link="carriage_z"/>
    <child link="upper_arm"/>
    <origin xyz="0 0.45 0.35" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.2217304763960306" upper="1.3962634015954636" effort="100" velocity="1.5"/>
  </joint>

  <joint name="theta4_elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.42" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.6179938779914944" upper="2.6179938779914944" effort="60" velocity="2.0"/>
  </joint>

  <joint name="theta5_wrist" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0 0 0.38" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="30" velocity="3.0"/>
  </joint>

  <joint name="gripper" type="fixed">
    <parent link="wrist"/>
    <child link="gripper_tip"/>
    <origin xyz="0 0 0.22" rpy="0 0 0"/>
  </joint>
</robot>
