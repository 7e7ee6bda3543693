<!--
  ROSI tracked inspection platform carrying a Kinova Gen3 7-DOF arm (spherical wrist).

  Kinematics: Kinova Gen3 chain figures as published in Kinova's kortex_description
  (body placements, joint axes, ranges); ROSI figures from Rocha et al. (2021)
  and the seed paper (flipper length, 45 deg/s flipper speed). The four flippers,
  driven in sync, raise the chassis like a prismatic joint: h = l_f cos(alpha)
  (paper eq. 4), modelled as the slide joint `flipper_height` with range [0, l_f].

  Conventions: the world frame is the robot's base frame F_0 (on the ground, under
  the chassis). Every body with a joint sits below a jointless world; the chassis
  body is at the origin because Pinocchio's MJCF parser drops the pose of a
  jointless root body (pinocchio issue #2782). No <frame> elements (also dropped).

  Simulation: each joint has a position servo (on the integrated speed command) and
  a velocity servo (speed feedforward); gravity is compensated on every body
  (gravcomp), as the Gen3's own low-level loop and the flipper drives do.
  Speed limits are stored as <custom> numerics (MJCF joints carry none).

  Arm dynamics: Kinova's URDF export of the Gen3 7-DOF with the vision module,
  github.com/Kinovarobotics/ros_kortex, kortex_description/arms/gen3/7dof/urdf/
  GEN3-7DOF-VISION_ARM_URDF_V12.urdf at commit 5f66bbd1be84cb699020621dc7c8f3df01394960
  (release 2.5.2, 2023-07-10; unchanged at 6cd75d45, 2024-03-19). Each URDF inertial
  has rpy = 0 and each URDF link frame is the MJCF body frame (the body pos/quat are the
  URDF joint origins), so the figures go in as printed: mass, centre of mass (body frame)
  and the full tensor at the centre of mass (fullinertia = ixx iyy izz ixy ixz iyz, the
  URDF's matrix entries). Torque limits: the URDF efforts, 39 N m on joints 1-4 and 9 N m
  on joints 5-7, as each joint's actuatorfrcrange (the clamp on the sum of its position
  and velocity servos; gravcomp is passive and not counted).

  link                    mass     CoM x      y          z          | ixx      iyy      izz      ixy      ixz      iyz
                          [kg]     [m]                              | [kg m^2]
  base_link               1.697    -0.000648  -0.000166   0.084487  | 0.004622 0.004495 0.002079  9e-06    6e-05    9e-06
  shoulder_link           1.3773   -2.3e-05   -0.010364  -0.07336   | 0.00457  0.004831 0.001409  1e-06    2e-06    0.000448
  half_arm_1_link         1.1636   -4.4e-05   -0.09958   -0.013278  | 0.011088 0.001072 0.011255  5e-06    0       -0.000691
  half_arm_2_link         1.1636   -4.4e-05   -0.006641  -0.117892  | 0.010932 0.011127 0.001043  0       -7e-06    0.000606
  forearm_link            0.9302   -1.8e-05   -0.075478  -0.015006  | 0.008147 0.000631 0.008316 -1e-06    0       -0.0005
  spherical_wrist_1_link  0.6781    1e-06     -0.009432  -0.063883  | 0.001596 0.001607 0.000399  0        0        0.000256
  spherical_wrist_2_link  0.6781    1e-06     -0.045483  -0.00965   | 0.001641 0.00041  0.001641  0        0       -0.000278
  bracelet_link           0.5006   -0.000281  -0.011402  -0.029798  | 0.000587 0.000369 0.000609  3e-06    3e-06    0.000118

  Bracelet: kortex_description's gen3_macro.xacro (ros_kortex since release 2.2, and
  ros2_kortex) gives the vision bracelet CoM (0.000281, 0.011402, -0.029798), 0.5 kg and
  iyz -0.000118: the figures of the 6-DOF arm (GEN3-6DOF_VISION_URDF_ARM_V01.urdf), whose
  bracelet frame is turned 180 deg about z from the 7-DOF's. In the 7-DOF frame the vision
  module lies on -y (bracelet_with_vision_link.STL reaches y = -0.0747 m, its volume
  centroid is at y = -0.0107 m), as in the V12 export used here. The other links' figures
  are the same in both xacros.
-->
<mujoco model="rosi_gen3">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <custom>
    <!-- flipper geometry and limits (paper eq. 4-5): l_f [m], alpha range [rad], speed [rad/s] -->
    <numeric name="flipper_length" data="0.3"/>
    <numeric name="flipper_alpha_range" data="0 1.5707963267948966"/>
    <numeric name="flipper_speed_limit" data="0.7853981633974483"/>
    <!-- joint speed limits [rad/s] from Kinova's URDF; flipper_height's is derived at run time -->
    <numeric name="velocity_limit:joint_1" data="1.3963"/>
    <numeric name="velocity_limit:joint_2" data="1.3963"/>
    <numeric name="velocity_limit:joint_3" data="1.3963"/>
    <numeric name="velocity_limit:joint_4" data="1.3963"/>
    <numeric name="velocity_limit:joint_5" data="1.2218"/>
    <numeric name="velocity_limit:joint_6" data="1.2218"/>
    <numeric name="velocity_limit:joint_7" data="1.2218"/>
  </custom>

  <default>
    <default class="robot">
      <!-- robot geoms collide with the inspected structure only (contype 2 / conaffinity 1) -->
      <geom contype="2" conaffinity="1" group="1" rgba="0.75 0.75 0.78 1"/>
      <joint damping="0.0" armature="0.1"/>
      <default class="wrist">
        <joint armature="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 0" gravcomp="1" childclass="robot">
      <joint name="flipper_height" type="slide" axis="0 0 1" range="0 0.3" armature="1"/>
      <inertial pos="0 0 0.25" mass="60" diaginertia="2.2 4.0 5.2"/>
      <geom name="chassis_box" type="box" pos="0 0 0.25" size="0.42 0.27 0.1" rgba="0.9 0.55 0.1 1"/>
      <geom name="track_left" type="capsule" fromto="-0.32 0.3 0.16 0.32 0.3 0.16" size="0.06" rgba="0.15 0.15 0.15 1"/>
      <geom name="track_right" type="capsule" fromto="-0.32 -0.3 0.16 0.32 -0.3 0.16" size="0.06" rgba="0.15 0.15 0.15 1"/>
      <!-- flippers drawn at alpha = 45 deg; their angle follows h = l_f cos(alpha), not drawn -->
      <geom name="flipper_fl" type="capsule" fromto="0.32 0.36 0.16 0.53 0.36 -0.05" size="0.04" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <geom name="flipper_fr" type="capsule" fromto="0.32 -0.36 0.16 0.53 -0.36 -0.05" size="0.04" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <geom name="flipper_rl" type="capsule" fromto="-0.32 0.36 0.16 -0.53 0.36 -0.05" size="0.04" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>
      <geom name="flipper_rr" type="capsule" fromto="-0.32 -0.36 0.16 -0.53 -0.36 -0.05" size="0.04" contype="0" conaffinity="0" rgba="0.2 0.2 0.2 1"/>

      <!-- Kinova Gen3 on the chassis' front deck -->
      <body name="base_link" pos="0.25 0 0.35" gravcomp="1">
        <inertial pos="-0.000648 -0.000166 0.084487" mass="1.697" fullinertia="0.004622 0.004495 0.002079 9e-06 6e-05 9e-06"/>
        <geom name="base_link_geom" type="capsule" fromto="0 0 0.01 0 0 0.12" size="0.045"/>
        <body name="shoulder_link" pos="0 0 0.15643" quat="0 1 0 0" gravcomp="1">
          <joint name="joint_1" axis="0 0 1" actuatorfrcrange="-39 39"/>
          <inertial pos="-2.3e-05 -0.010364 -0.07336" mass="1.3773" fullinertia="0.00457 0.004831 0.001409 1e-06 2e-06 0.000448"/>
          <geom name="shoulder_link_geom" type="capsule" fromto="0 0 0 0 0 -0.10" size="0.045"/>
          <body name="half_arm_1_link" pos="0 0.005375 -0.12838" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
            <joint name="joint_2" axis="0 0 1" range="-2.2497 2.2497" actuatorfrcrange="-39 39"/>
            <inertial pos="-4.4e-05 -0.09958 -0.013278" mass="1.1636" fullinertia="0.011088 0.001072 0.011255 5e-06 0 -0.000691"/>
            <geom name="half_arm_1_link_geom" type="capsule" fromto="0 0 0 0 -0.18 0" size="0.043"/>
            <body name="half_arm_2_link" pos="0 -0.21038 -0.006375" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1">
              <joint name="joint_3" axis="0 0 1" actuatorfrcrange="-39 39"/>
              <inertial pos="-4.4e-05 -0.006641 -0.117892" mass="1.1636" fullinertia="0.010932 0.011127 0.001043 0 -7e-06 0.000606"/>
              <geom name="half_arm_2_link_geom" type="capsule" fromto="0 0 0 0 0 -0.18" size="0.043"/>
              <body name="forearm_link" pos="0 0.006375 -0.21038" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
                <joint name="joint_4" axis="0 0 1" range="-2.5796 2.5796" actuatorfrcrange="-39 39"/>
                <inertial pos="-1.8e-05 -0.075478 -0.015006" mass="0.9302" fullinertia="0.008147 0.000631 0.008316 -1e-06 0 -0.0005"/>
                <geom name="forearm_link_geom" type="capsule" fromto="0 0 0 0 -0.175 0" size="0.04"/>
                <body name="spherical_wrist_1_link" pos="0 -0.20843 -0.006375" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1" childclass="wrist">
                  <joint name="joint_5" axis="0 0 1" actuatorfrcrange="-9 9"/>
                  <inertial pos="1e-06 -0.009432 -0.063883" mass="0.6781" fullinertia="0.001596 0.001607 0.000399 0 0 0.000256"/>
                  <geom name="spherical_wrist_1_link_geom" type="capsule" fromto="0 0 -0.01 0 0 -0.085" size="0.035"/>
                  <body name="spherical_wrist_2_link" pos="0 0.00017505 -0.10593" quat="0.7071067811865476 0.7071067811865476 0 0" gravcomp="1">
                    <joint name="joint_6" axis="0 0 1" range="-2.0996 2.0996" actuatorfrcrange="-9 9"/>
                    <inertial pos="1e-06 -0.045483 -0.00965" mass="0.6781" fullinertia="0.001641 0.00041 0.001641 0 0 -0.000278"/>
                    <geom name="spherical_wrist_2_link_geom" type="capsule" fromto="0 0 0 0 -0.085 0" size="0.035"/>
                    <body name="bracelet_link" pos="0 -0.10593 -0.00017505" quat="0.7071067811865476 -0.7071067811865476 0 0" gravcomp="1">
                      <joint name="joint_7" axis="0 0 1" actuatorfrcrange="-9 9"/>
                      <inertial pos="-0.000281 -0.011402 -0.029798" mass="0.5006" fullinertia="0.000587 0.000369 0.000609 3e-06 3e-06 0.000118"/>
                      <geom name="bracelet_link_geom" type="capsule" fromto="0 0 0 0 0 -0.045" size="0.035"/>
                      <site name="end_effector" pos="0 0 -0.061525" quat="0 1 0 0" size="0.01" rgba="1 0 0 1"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- start posture: alpha = 45 deg (h = l_f cos 45 deg); chosen by a search over postures for
         margin on the paper's sine (every ranged joint >= 14 % of its range from its ends,
         sigma_min(J_r) >= 0.02 along the path); the inserted link points down and to the right -->
    <key name="home" qpos="0.21213203435596426 1.6004 0.6513 -0.1297 1.7784 0.5721 -0.956 1.2283"
         ctrl="0.21213203435596426 0 1.6004 0 0.6513 0 -0.1297 0 1.7784 0 0.5721 0 -0.956 0 1.2283 0"/>
    <!-- teleoperation start (tasks/teleop.toml): chosen by a search over postures for the largest
         smallest reach of `cjik reach` along +-x, +-y, +-z: 31.7 mm (+z; home: 15 mm, +y), each
         stopped by the flipper height's range end (the opening 56 mm from the wrist centre levers
         the elbow 4.6 times the tool's sideways motion, and the flipper takes up the difference;
         no searched posture reached 4 cm). The link 24 deg below horizontal through an opening beside
         the right track, the tool beyond it; every ranged joint >= 22 % of its range from its ends,
         sigma_min(J_r) 0.022, the scene 40 mm from the arm and >= 25 mm along the first 31.7 mm of
         each of the six moves (along +x the forearm meets the hole's rim at 90 mm) -->
    <key name="teleop" qpos="0.1681 0.9434 0.5809 -2.7832 -1.4395 1.8045 -0.9818 -0.4289"
         ctrl="0.1681 0 0.9434 0 0.5809 0 -2.7832 0 -1.4395 0 1.8045 0 -0.9818 0 -0.4289 0"/>
  </keyframe>

  <actuator>
    <!-- position servo on the integrated speed command + velocity servo (speed feedforward);
         the arm joints' actuatorfrcrange clamps their sum to Kinova's torque limit -->
    <position name="flipper_height_pos" joint="flipper_height" kp="200000"/>
    <velocity name="flipper_height_vel" joint="flipper_height" kv="20000"/>
    <position name="joint_1_pos" joint="joint_1" kp="2000"/>
    <velocity name="joint_1_vel" joint="joint_1" kv="100"/>
    <position name="joint_2_pos" joint="joint_2" kp="2000"/>
    <velocity name="joint_2_vel" joint="joint_2" kv="100"/>
    <position name="joint_3_pos" joint="joint_3" kp="2000"/>
    <velocity name="joint_3_vel" joint="joint_3" kv="100"/>
    <position name="joint_4_pos" joint="joint_4" kp="2000"/>
    <velocity name="joint_4_vel" joint="joint_4" kv="100"/>
    <position name="joint_5_pos" joint="joint_5" kp="500"/>
    <velocity name="joint_5_vel" joint="joint_5" kv="25"/>
    <position name="joint_6_pos" joint="joint_6" kp="500"/>
    <velocity name="joint_6_vel" joint="joint_6" kv="25"/>
    <position name="joint_7_pos" joint="joint_7" kp="500"/>
    <velocity name="joint_7_vel" joint="joint_7" kv="25"/>
  </actuator>
</mujoco>
