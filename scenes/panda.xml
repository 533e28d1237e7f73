<!-- Franka Emika Panda for hulc2-app.
     Kinematics follow Franka's published DH parameters and the standard joint limits
     (frankaemika.github.io/docs/control_parameters.html). Mesh files come from the
     gymnasium-robotics package and are resolved at load time (hulc2_app/sim/scene.py):
     "visual/*" is the full set (browser, group 1), "collision/*" the low-poly convex set
     (offscreen cameras, group 2, and contact geometry for the wrist and hand, group 3). -->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <asset>
    <material name="panda_white" rgba="0.94 0.94 0.92 1"/>
    <material name="panda_dark" rgba="0.22 0.22 0.24 1"/>
    <mesh name="link0_full" file="visual/link0.stl"/>
    <mesh name="link1_full" file="visual/link1.stl"/>
    <mesh name="link2_full" file="visual/link2.stl"/>
    <mesh name="link3_full" file="visual/link3.stl"/>
    <mesh name="link4_full" file="visual/link4.stl"/>
    <mesh name="link5_full" file="visual/link5.stl"/>
    <mesh name="link6_full" file="visual/link6.stl"/>
    <mesh name="link7_full" file="visual/link7.stl"/>
    <mesh name="hand_full" file="visual/hand.stl"/>
    <mesh name="finger_full" file="visual/finger.stl"/>
    <mesh name="link0_low" file="collision/link0.stl"/>
    <mesh name="link1_low" file="collision/link1.stl"/>
    <mesh name="link2_low" file="collision/link2.stl"/>
    <mesh name="link3_low" file="collision/link3.stl"/>
    <mesh name="link4_low" file="collision/link4.stl"/>
    <mesh name="link5_low" file="collision/link5.stl"/>
    <mesh name="link6_low" file="collision/link6.stl"/>
    <mesh name="link7_low" file="collision/link7.stl"/>
    <mesh name="hand_low" file="collision/hand.stl"/>
    <mesh name="finger_low" file="collision/finger.stl"/>
  </asset>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1"/>
      <position kp="4500" kv="450" forcerange="-87 87"/>
      <default class="full">
        <geom type="mesh" group="1" contype="0" conaffinity="0" density="0" material="panda_white"/>
      </default>
      <default class="low">
        <geom type="mesh" group="2" contype="0" conaffinity="0" density="0" material="panda_white"/>
      </default>
      <!-- Robot geoms collide with the scene and blocks but not with each other (bit 2). -->
      <default class="contact">
        <geom group="3" contype="2" conaffinity="1" density="0" rgba="0.5 0.6 0.7 1"/>
        <default class="pad">
          <geom type="box" friction="1.5 0.01 0.001" condim="4" solref="0.004 1" solimp="0.95 0.99 0.001"/>
        </default>
      </default>
      <default class="wrist">
        <joint damping="0.5"/>
        <position kp="2000" kv="200" forcerange="-12 12"/>
      </default>
      <default class="finger">
        <joint type="slide" range="0 0.04" damping="20" armature="0.05"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial pos="-0.041 -0.0001 0.05" mass="0.63" diaginertia="0.0032 0.0032 0.0032"/>
      <geom class="full" mesh="link0_full"/>
      <geom class="low" mesh="link0_low"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial pos="0.0039 0.0021 -0.0476" mass="4.97" diaginertia="0.70337 0.70661 0.0091170"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <geom class="full" mesh="link1_full"/>
        <geom class="low" mesh="link1_low"/>
        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <inertial pos="-0.0031 -0.0287 0.0035" mass="0.646" diaginertia="0.0079620 0.02811 0.025995"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628"/>
          <geom class="full" mesh="link2_full"/>
          <geom class="low" mesh="link2_low"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial pos="0.0275 0.0393 -0.0666" mass="3.2286" diaginertia="0.037242 0.036155 0.01083"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <geom class="full" mesh="link3_full"/>
            <geom class="low" mesh="link3_low"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial pos="-0.0532 0.1044 0.0274" mass="3.5879" diaginertia="0.025853 0.019552 0.028323"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698"/>
              <geom class="full" mesh="link4_full"/>
              <geom class="low" mesh="link4_low"/>
              <geom class="contact" type="mesh" mesh="link4_low"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial pos="-0.0119 0.0413 -0.0383" mass="1.2259" diaginertia="0.035549 0.029474 0.008627"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" class="wrist"/>
                <geom class="full" mesh="link5_full"/>
                <geom class="low" mesh="link5_low"/>
                <geom class="contact" type="mesh" mesh="link5_low"/>
                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <inertial pos="0.0601 -0.0141 -0.0105" mass="1.6666" diaginertia="0.001964 0.004354 0.005433"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" class="wrist"/>
                  <geom class="full" mesh="link6_full"/>
                  <geom class="low" mesh="link6_low"/>
                  <geom class="contact" type="mesh" mesh="link6_low"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial pos="0.0105 0.0104 0.0791" mass="0.7355" diaginertia="0.012516 0.010027 0.004815"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" class="wrist"/>
                    <geom class="full" mesh="link7_full" material="panda_dark"/>
                    <geom class="low" mesh="link7_low" material="panda_dark"/>
                    <geom class="contact" type="mesh" mesh="link7_low"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial pos="-0.01 0 0.03" mass="0.73" diaginertia="0.001 0.0025 0.0017"/>
                      <geom class="full" mesh="hand_full"/>
                      <geom class="low" mesh="hand_low"/>
                      <geom class="contact" type="mesh" mesh="hand_low"/>
                      <!-- Tool centre point: between the finger pads; z points out of the hand,
                           y is the fingers' opening axis. -->
                      <site name="tcp" pos="0 0 0.1034" size="0.005" group="4" rgba="1 0 0 1"/>
                      <camera name="gripper" pos="0.05 0 0.04" xyaxes="0 -1 0 -0.98 0 -0.196" fovy="75"/>
                      <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                        <inertial pos="0 0.0118 0.025" mass="0.015" diaginertia="2.4e-06 2.4e-06 2.4e-06"/>
                        <joint name="finger_left" axis="0 1 0" class="finger"/>
                        <geom class="full" mesh="finger_full" material="panda_dark"/>
                        <geom class="low" mesh="finger_low" material="panda_dark"/>
                        <geom class="contact" type="box" pos="0 0.015 0.016" size="0.0105 0.007 0.016"/>
                        <geom name="pad_left" class="pad" pos="0 0.0065 0.0435" size="0.0095 0.0045 0.0115"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1" gravcomp="1">
                        <inertial pos="0 0.0118 0.025" mass="0.015" diaginertia="2.4e-06 2.4e-06 2.4e-06"/>
                        <joint name="finger_right" axis="0 1 0" class="finger"/>
                        <geom class="full" mesh="finger_full" material="panda_dark"/>
                        <geom class="low" mesh="finger_low" material="panda_dark"/>
                        <geom class="contact" type="box" pos="0 0.015 0.016" size="0.0105 0.007 0.016"/>
                        <geom name="pad_right" class="pad" pos="0 0.0065 0.0435" size="0.0095 0.0045 0.0115"/>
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

  <!-- The two fingers move together, as on the real gripper. -->
  <equality>
    <joint joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position class="panda" name="joint1" joint="joint1" ctrlrange="-2.8973 2.8973"/>
    <position class="panda" name="joint2" joint="joint2" ctrlrange="-1.7628 1.7628"/>
    <position class="panda" name="joint3" joint="joint3" ctrlrange="-2.8973 2.8973"/>
    <position class="panda" name="joint4" joint="joint4" ctrlrange="-3.0718 -0.0698"/>
    <position class="wrist" name="joint5" joint="joint5" ctrlrange="-2.8973 2.8973"/>
    <position class="wrist" name="joint6" joint="joint6" ctrlrange="-0.0175 3.7525"/>
    <position class="wrist" name="joint7" joint="joint7" ctrlrange="-2.8973 2.8973"/>
    <!-- Gripper: the command is a finger opening in metres; kp and forcerange give about 20 N
         of grip on a 4 cm block and close a 8 cm opening in about 0.3 s. -->
    <position class="panda" name="gripper" joint="finger_left" ctrlrange="0 0.04" kp="1000" kv="20" forcerange="-20 20"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 -0.3 0 -2.2 0 1.9 0.785398 0.04 0.04"
         ctrl="0 -0.3 0 -2.2 0 1.9 0.785398 0.04"/>
  </keyframe>
</mujoco>
