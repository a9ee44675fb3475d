<?xml version="1.0"?>
<!--
  UR5 (Universal Robots), kinematics only: no meshes, no collision geometry, no inertias, so that it
  loads offline with any URDF parser (pinocchio treats links without <inertial> as massless).

  Written for spherevs from the UR5's published standard Denavit-Hartenberg parameters
  (T_{i-1,i} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), theta_i = q_i, no joint offsets):

     i   d_i (m)    a_i (m)    alpha_i (rad)
     1   0.089159   0          pi/2
     2   0          -0.425     0
     3   0          -0.39225   0
     4   0.10915    0          pi/2
     5   0.09465    0          -pi/2
     6   0.0823     0          0

  Every URDF joint rotates about its own z axis, and the constant part of DH row i-1
  (Tz(d) Tx(a) Rx(alpha): xyz = (a, 0, d), rpy = (alpha, 0, 0)) is the <origin> of joint i, so link
  frame i is exactly DH frame i-1 rotated by q_i. The fixed joint "flange" adds the last row: the
  frame "tool0" is DH frame 6 (z along the axis of joint 6, pointing out of the flange).
  base_link is DH frame 0 (z along the axis of joint 1, up).

  Limits: positions +-2 pi rad on all joints, velocities 3.15 rad/s, efforts 150 N m (joints 1-3)
  and 28 N m (joints 4-6).
-->
<robot name="ur5">
  <link name="base_link"/>
  <link name="shoulder_link"/>
  <link name="upper_arm_link"/>
  <link name="forearm_link"/>
  <link name="wrist_1_link"/>
  <link name="wrist_2_link"/>
  <link name="wrist_3_link"/>
  <link name="tool0"/>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="150"/>
  </joint>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="150"/>
  </joint>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="150"/>
  </joint>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="28"/>
  </joint>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="28"/>
  </joint>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.15" effort="28"/>
  </joint>

  <joint name="flange" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
</robot>
