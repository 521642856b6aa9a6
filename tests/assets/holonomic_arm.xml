<!-- A test model as robots are published: a 7-DoF arm on a holonomic base whose planar joints are
     named joint_x / joint_y / joint_th (no ranges), a large base box, capsule links, hinges
     without a range, and a 2-finger gripper whose right finger follows the left one through an
     equality constraint. The arm keypoint is the site `grasp`; `home` is the start pose. -->
<mujoco model="holonomic_arm">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <geom contype="1" conaffinity="1" density="500" rgba="0.3 0.3 0.35 1"/>
    <joint damping="1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" contype="0" conaffinity="0"/>
    <body name="base_link">
      <joint name="joint_x" type="slide" axis="1 0 0"/>
      <joint name="joint_y" type="slide" axis="0 1 0"/>
      <joint name="joint_th" type="hinge" axis="0 0 1"/>
      <geom name="base" type="box" pos="0 0 0.18" size="0.32 0.28 0.13"/>
      <geom name="column" type="box" pos="-0.12 0 0.55" size="0.07 0.09 0.24"/>
      <geom name="bumper_visual" type="cylinder" pos="0.3 0 0.06" size="0.04 0.2"
            euler="1.5708 0 0" contype="0" conaffinity="0"/>
      <body name="link1" pos="0.02 0 0.82">
        <joint name="arm_j1" type="hinge" axis="0 0 1"/>
        <geom name="link1" type="capsule" fromto="0 0 0 0 0 0.12" size="0.05"/>
        <body name="link2" pos="0 0 0.12">
          <joint name="arm_j2" type="hinge" axis="0 1 0" range="-2.0 2.0"/>
          <geom name="link2" type="capsule" fromto="0 0 0 0 0 0.2" size="0.045"/>
          <body name="link3" pos="0 0 0.2">
            <joint name="arm_j3" type="hinge" axis="0 0 1"/>
            <geom name="link3" type="capsule" fromto="0 0 0 0 0 0.12" size="0.04"/>
            <body name="link4" pos="0 0 0.12">
              <joint name="arm_j4" type="hinge" axis="0 1 0" range="-2.5 0.2"/>
              <geom name="link4" type="capsule" fromto="0 0 0 0 0 0.2" size="0.035"/>
              <body name="link5" pos="0 0 0.2">
                <joint name="arm_j5" type="hinge" axis="0 0 1"/>
                <geom name="link5" type="capsule" fromto="0 0 0 0 0 0.1" size="0.03"/>
                <body name="link6" pos="0 0 0.1">
                  <joint name="arm_j6" type="hinge" axis="0 1 0" range="-2.0 2.0"/>
                  <geom name="link6" type="capsule" fromto="0 0 0 0 0 0.06" size="0.03"/>
                  <body name="link7" pos="0 0 0.06">
                    <joint name="arm_j7" type="hinge" axis="0 0 1"/>
                    <geom name="palm" type="box" pos="0 0 0.03" size="0.04 0.05 0.03"/>
                    <site name="grasp" pos="0 0 0.13"/>
                    <body name="finger_left" pos="0 0.02 0.06">
                      <joint name="finger_left" type="slide" axis="0 1 0" range="0 0.04"/>
                      <geom name="finger_left" type="box" pos="0 0.008 0.05" size="0.01 0.008 0.05"/>
                    </body>
                    <body name="finger_right" pos="0 -0.02 0.06">
                      <joint name="finger_right" type="slide" axis="0 -1 0" range="0 0.04"/>
                      <geom name="finger_right" type="box" pos="0 -0.008 0.05" size="0.01 0.008 0.05"/>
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
  <equality>
    <joint joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0"/>
  </equality>
  <keyframe>
    <key name="home" qpos="0 0 0  0 0.6 0 -1.6 0 1.0 0  0.03 0.03"/>
  </keyframe>
</mujoco>
