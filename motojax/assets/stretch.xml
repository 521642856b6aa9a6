<!-- A Hello-Robot-Stretch-like mobile manipulator, written for motojax from public kinematic
     facts (footprint, mast height, lift and arm travel, wrist yaw range). Primitive geoms only;
     one joint per body so that every kinematics library can read it. The arm keypoint is the
     site `grasp_center`. The telescoping arm is a fixed sleeve on the lift plus a moving inner
     tube long enough that no gap opens along the arm at any extension. -->
<mujoco model="stretch">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="1" conaffinity="1" density="500" rgba="0.2 0.2 0.22 1"/>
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
          <geom name="base" type="box" pos="0 0 0.125" size="0.17 0.165 0.075"/>
          <geom name="mast" type="box" pos="-0.08 -0.04 0.79" size="0.035 0.035 0.59"/>
          <geom name="head" type="box" pos="-0.06 -0.04 1.345" size="0.05 0.06 0.035"/>
          <geom name="caster_visual" type="sphere" pos="-0.12 0 0.03" size="0.03"
                contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>
          <site name="head_camera" pos="-0.02 -0.04 1.345"/>
          <body name="lift_link" pos="0 -0.04 0.2">
            <joint name="joint_lift" type="slide" axis="0 0 1" range="0 1.1"/>
            <geom name="carriage" type="box" pos="-0.08 0 0" size="0.055 0.055 0.05"/>
            <geom name="arm_sleeve" type="box" pos="0 -0.15 0" size="0.03 0.15 0.025"/>
            <body name="arm_link">
              <joint name="joint_arm" type="slide" axis="0 -1 0" range="0 0.52"/>
              <geom name="arm_tube" type="box" pos="0 -0.05 0" size="0.022 0.25 0.018"/>
              <body name="wrist_link" pos="0 -0.30 0">
                <joint name="joint_wrist_yaw" type="hinge" axis="0 0 1" range="-1.39 4.42"/>
                <geom name="wrist" type="cylinder" pos="0 0 -0.02" size="0.025 0.03"/>
                <geom name="gripper_body" type="box" pos="0 -0.08 -0.05" size="0.03 0.06 0.03"/>
                <geom name="finger_left" type="box" pos="0.03 -0.185 -0.05" size="0.008 0.045 0.012"/>
                <geom name="finger_right" type="box" pos="-0.03 -0.185 -0.05" size="0.008 0.045 0.012"/>
                <site name="grasp_center" pos="0 -0.23 -0.05"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="0 0 0 0.3 0 0"/>
  </keyframe>
</mujoco>
