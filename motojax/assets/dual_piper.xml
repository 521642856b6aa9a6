<!-- A dual-arm holonomic mobile manipulator written for motojax: a HEXMOVE-like base
     (0.6 m x 0.5 m), a torso, and two AgileX-PiPER-like 6-DoF arms built from public kinematic
     facts (joint ranges; base-to-shoulder 0.123 m, upper arm 0.285 m, forearm 0.252 m,
     wrist-to-flange 0.091 m, flange to gripper centre 0.135 m). Primitive geoms only, one joint
     per body. Arm keypoints: sites `left_grasp` and `right_grasp`. -->
<mujoco model="dual_piper">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="1" conaffinity="1" density="500" rgba="0.25 0.25 0.3 1"/>
    <joint damping="1"/>
  </default>
  <worldbody>
    <body name="base_x_link">
      <joint name="base_x" type="slide" axis="1 0 0" range="-50 50"/>
      <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
      <body name="base_y_link">
        <joint name="base_y" type="slide" axis="0 1 0" range="-50 50"/>
        <inertial pos="0 0 0" mass="0.1" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="base_link">
          <joint name="base_yaw" type="hinge" axis="0 0 1" range="-3.14159265 3.14159265"/>
          <geom name="base" type="box" pos="0 0 0.2" size="0.3 0.25 0.15"/>
          <geom name="torso" type="box" pos="-0.1 0 0.65" size="0.08 0.12 0.3"/>
          <geom name="shoulder_bar" type="box" pos="0.02 0 0.97" size="0.1 0.26 0.03"/>
          <geom name="head" type="box" pos="-0.05 0 1.2" size="0.04 0.08 0.04"/>
          <geom name="wheel_visual" type="cylinder" pos="0.2 0.2 0.05" size="0.05 0.02"
                contype="0" conaffinity="0"/>
          <site name="head_camera" pos="0 0 1.2"/>
          <body name="left_base" pos="0.12 0.2 1.0">
            <geom name="left_mount" type="cylinder" pos="0 0 0.03" size="0.045 0.03"/>
            <body name="left_link1">
              <joint name="left_j1" type="hinge" axis="0 0 1" range="-2.618 2.618"/>
              <geom name="left_link1" type="capsule" fromto="0 0 0.04 0 0 0.123" size="0.04"/>
              <body name="left_link2" pos="0 0 0.123">
                <joint name="left_j2" type="hinge" axis="0 1 0" range="0 3.14"/>
                <geom name="left_upper" type="capsule" fromto="0 0 0 0 0 0.285" size="0.035"/>
                <body name="left_link3" pos="0 0 0.285">
                  <joint name="left_j3" type="hinge" axis="0 1 0" range="-2.697 0"/>
                  <geom name="left_forearm" type="capsule" fromto="0 0 0 0 0 0.16" size="0.03"/>
                  <body name="left_link4" pos="0 0 0.16">
                    <joint name="left_j4" type="hinge" axis="0 0 1" range="-1.832 1.832"/>
                    <geom name="left_forearm2" type="capsule" fromto="0 0 0 0 0 0.092" size="0.028"/>
                    <body name="left_link5" pos="0 0 0.092">
                      <joint name="left_j5" type="hinge" axis="0 1 0" range="-1.22 1.22"/>
                      <geom name="left_wrist" type="capsule" fromto="0 0 0 0 0 0.091" size="0.027"/>
                      <body name="left_link6" pos="0 0 0.091">
                        <joint name="left_j6" type="hinge" axis="0 0 1" range="-3.14 3.14"/>
                        <geom name="left_palm" type="box" pos="0 0 0.03" size="0.035 0.045 0.03"/>
                        <geom name="left_finger_a" type="box" pos="0 0.03 0.1" size="0.01 0.008 0.04"/>
                        <geom name="left_finger_b" type="box" pos="0 -0.03 0.1" size="0.01 0.008 0.04"/>
                        <site name="left_grasp" pos="0 0 0.135"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
          <body name="right_base" pos="0.12 -0.2 1.0">
            <geom name="right_mount" type="cylinder" pos="0 0 0.03" size="0.045 0.03"/>
            <body name="right_link1">
              <joint name="right_j1" type="hinge" axis="0 0 1" range="-2.618 2.618"/>
              <geom name="right_link1" type="capsule" fromto="0 0 0.04 0 0 0.123" size="0.04"/>
              <body name="right_link2" pos="0 0 0.123">
                <joint name="right_j2" type="hinge" axis="0 1 0" range="0 3.14"/>
                <geom name="right_upper" type="capsule" fromto="0 0 0 0 0 0.285" size="0.035"/>
                <body name="right_link3" pos="0 0 0.285">
                  <joint name="right_j3" type="hinge" axis="0 1 0" range="-2.697 0"/>
                  <geom name="right_forearm" type="capsule" fromto="0 0 0 0 0 0.16" size="0.03"/>
                  <body name="right_link4" pos="0 0 0.16">
                    <joint name="right_j4" type="hinge" axis="0 0 1" range="-1.832 1.832"/>
                    <geom name="right_forearm2" type="capsule" fromto="0 0 0 0 0 0.092" size="0.028"/>
                    <body name="right_link5" pos="0 0 0.092">
                      <joint name="right_j5" type="hinge" axis="0 1 0" range="-1.22 1.22"/>
                      <geom name="right_wrist" type="capsule" fromto="0 0 0 0 0 0.091" size="0.027"/>
                      <body name="right_link6" pos="0 0 0.091">
                        <joint name="right_j6" type="hinge" axis="0 0 1" range="-3.14 3.14"/>
                        <geom name="right_palm" type="box" pos="0 0 0.03" size="0.035 0.045 0.03"/>
                        <geom name="right_finger_a" type="box" pos="0 0.03 0.1" size="0.01 0.008 0.04"/>
                        <geom name="right_finger_b" type="box" pos="0 -0.03 0.1" size="0.01 0.008 0.04"/>
                        <site name="right_grasp" pos="0 0 0.135"/>
                      </body>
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
    <key name="home" qpos="0 0 0  0 0.4 -1.2 0 0.8 0  0 0.4 -1.2 0 0.8 0"/>
  </keyframe>
</mujoco>
