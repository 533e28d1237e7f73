<!-- The hulc2-app play table: a CALVIN-like desk in front of a Franka Panda.
     World frame: origin at the robot base on the table top, x away from the robot, y to its left.
     Contact bits: 1 static furniture, 2 robot (scenes/panda.xml), 4 blocks, 8 moving furniture.
     Blocks touch everything; moving furniture touches only the robot and the blocks, so the drawer
     and the door slide on their joints without rubbing on the cabinet. -->
<mujoco model="playtable">
  <compiler angle="radian" autolimits="true"/>
  <!-- 33 steps of 1/495 s make one 15 Hz control step exactly. -->
  <option timestep="0.0020202020202" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <!-- userdata holds light states, button latches and the controller target (sim/env.py),
       so mj_getState captures everything needed to restore and re-render a frame. -->
  <size memory="8M" nuserdata="14"/>

  <visual>
    <global offwidth="200" offheight="200"/>
    <quality offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05"/>
  </visual>

  <asset>
    <material name="wood" rgba="0.72 0.56 0.40 1"/>
    <material name="furniture" rgba="0.85 0.82 0.76 1"/>
    <material name="drawer" rgba="0.55 0.42 0.30 1"/>
    <material name="door" rgba="0.58 0.66 0.72 1"/>
    <material name="metal" rgba="0.35 0.35 0.38 1"/>
    <material name="floor" rgba="0.30 0.32 0.34 1"/>
    <material name="red" rgba="0.85 0.12 0.10 1"/>
    <material name="blue" rgba="0.12 0.30 0.85 1"/>
    <material name="pink" rgba="0.95 0.45 0.75 1"/>
    <material name="button_red" rgba="0.80 0.10 0.10 1"/>
    <material name="button_green" rgba="0.10 0.65 0.15 1"/>
    <material name="button_blue" rgba="0.10 0.25 0.80 1"/>
    <!-- A lamp shows its light state by switching between these two materials (sim/env.py). -->
    <material name="lamp_red_off" rgba="0.30 0.08 0.08 1"/>
    <material name="lamp_red_on" rgba="1.0 0.25 0.20 1" emission="1"/>
    <material name="lamp_green_off" rgba="0.08 0.25 0.08 1"/>
    <material name="lamp_green_on" rgba="0.30 1.0 0.30 1" emission="1"/>
    <material name="lamp_blue_off" rgba="0.08 0.10 0.30 1"/>
    <material name="lamp_blue_on" rgba="0.30 0.45 1.0 1" emission="1"/>
  </asset>

  <default>
    <default class="static">
      <geom type="box" contype="1" conaffinity="4" group="0" material="furniture" friction="0.8 0.005 0.0001"/>
    </default>
    <default class="moving">
      <geom type="box" contype="8" conaffinity="6" group="0" density="400" friction="0.8 0.005 0.0001"/>
    </default>
    <default class="block">
      <geom type="box" contype="4" conaffinity="15" group="0" density="600" condim="4"
            friction="1 0.01 0.001" solref="0.004 1"/>
      <joint damping="0.0005"/>
    </default>
    <default class="lamp">
      <geom type="sphere" size="0.02" contype="0" conaffinity="0" group="0"/>
    </default>
    <default class="button">
      <joint type="slide" axis="0 0 1" range="-0.02 0" stiffness="60" springref="0.01" damping="2"/>
      <geom type="cylinder" contype="8" conaffinity="6" group="0" size="0.018 0.01" pos="0 0 0.026" mass="0.02"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0.4 0 2" dir="0.2 0.1 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor" contype="1" conaffinity="4"/>
    <geom name="table" class="static" pos="0.35 0 -0.02" size="0.55 0.65 0.02" material="wood"/>
    <site name="robot_mount" pos="0 0 0"/>

    <!-- Cabinet holding the drawer; its top plate is the drawer_top surface. Furniture keeps
         more than a hand's half-width (10.3 cm) from the table's block area, and everything a
         hand may pass over while grasping on the table is lower than 4.7 cm. -->
    <body name="cabinet" pos="0.545 -0.33 0">
      <geom name="drawer_top" class="static" pos="0 0 0.095" size="0.125 0.13 0.005"/>
      <geom name="cabinet_left" class="static" pos="0 0.125 0.045" size="0.125 0.005 0.045"/>
      <geom name="cabinet_right" class="static" pos="0 -0.125 0.045" size="0.125 0.005 0.045"/>
      <geom name="cabinet_back" class="static" pos="0.12 0 0.045" size="0.005 0.13 0.045"/>
    </body>
    <body name="drawer" pos="0.545 -0.33 0">
      <joint name="drawer" type="slide" axis="-1 0 0" range="0 0.22" damping="8" frictionloss="0.3"/>
      <geom name="drawer" class="moving" material="drawer" pos="0 0 0.006" size="0.118 0.118 0.004"/>
      <geom name="drawer_wall_left" class="moving" material="drawer" pos="0 0.113 0.025" size="0.118 0.005 0.015"/>
      <geom name="drawer_wall_right" class="moving" material="drawer" pos="0 -0.113 0.025" size="0.118 0.005 0.015"/>
      <geom name="drawer_wall_back" class="moving" material="drawer" pos="0.113 0 0.025" size="0.005 0.118 0.015"/>
      <geom name="drawer_front" class="moving" material="drawer" pos="-0.123 0 0.05" size="0.005 0.124 0.045"/>
      <geom name="drawer_handle" class="moving" material="metal" type="capsule" size="0.008"
            fromto="-0.178 -0.05 0.075 -0.178 0.05 0.075"/>
      <geom class="moving" material="metal" pos="-0.153 0.05 0.075" size="0.025 0.005 0.005"/>
      <geom class="moving" material="metal" pos="-0.153 -0.05 0.075" size="0.025 0.005 0.005"/>
      <site name="drawer_handle" pos="-0.178 0 0.075" size="0.005" group="4"/>
    </body>

    <!-- Shelf (the slider surface) behind a low sliding door with a knob on its top edge. -->
    <body name="shelf" pos="0.6925 0.15 0">
      <geom name="slider" class="static" pos="0 0 0.03" size="0.0575 0.23 0.03"/>
      <geom name="slider_lip_back" class="static" pos="0.0525 0 0.075" size="0.005 0.23 0.015"/>
      <geom name="slider_lip_left" class="static" pos="0 0.225 0.075" size="0.0575 0.005 0.015"/>
      <geom name="slider_lip_right" class="static" pos="0 -0.225 0.075" size="0.0575 0.005 0.015"/>
    </body>
    <body name="slider_door" pos="0.62 0 0">
      <joint name="slider" type="slide" axis="0 1 0" range="0 0.28" damping="8" frictionloss="0.3"/>
      <geom name="slider_door" class="moving" material="door" pos="0 0 0.0375" size="0.005 0.10 0.0325"/>
      <geom name="slider_knob" class="moving" material="metal" type="cylinder" pos="0 0 0.09" size="0.012 0.02"/>
      <site name="slider_knob" pos="0 0 0.09" size="0.005" group="4"/>
    </body>

    <!-- Three push buttons; a press past mid-travel toggles the lamp behind it. -->
    <geom name="button_red_base" class="static" type="cylinder" pos="0.40 0.37 0.008" size="0.025 0.008" material="metal"/>
    <geom name="button_green_base" class="static" type="cylinder" pos="0.48 0.37 0.008" size="0.025 0.008" material="metal"/>
    <geom name="button_blue_base" class="static" type="cylinder" pos="0.56 0.37 0.008" size="0.025 0.008" material="metal"/>
    <body name="button_red" pos="0.40 0.37 0" childclass="button">
      <joint name="button_red"/>
      <geom name="button_red" material="button_red"/>
    </body>
    <body name="button_green" pos="0.48 0.37 0" childclass="button">
      <joint name="button_green"/>
      <geom name="button_green" material="button_green"/>
    </body>
    <body name="button_blue" pos="0.56 0.37 0" childclass="button">
      <joint name="button_blue"/>
      <geom name="button_blue" material="button_blue"/>
    </body>
    <geom name="lamp_red" class="lamp" pos="0.40 0.45 0.02" material="lamp_red_off"/>
    <geom name="lamp_green" class="lamp" pos="0.48 0.45 0.02" material="lamp_green_off"/>
    <geom name="lamp_blue" class="lamp" pos="0.56 0.45 0.02" material="lamp_blue_off"/>

    <!-- Open container (a low tray) on the table. -->
    <body name="container_body" pos="0.27 0.17 0">
      <geom name="container" class="static" pos="0 0 0.005" size="0.09 0.09 0.005" material="metal"/>
      <geom name="container_wall_front" class="static" pos="-0.085 0 0.0225" size="0.005 0.09 0.0125" material="metal"/>
      <geom name="container_wall_back" class="static" pos="0.085 0 0.0225" size="0.005 0.09 0.0125" material="metal"/>
      <geom name="container_wall_left" class="static" pos="0 0.085 0.0225" size="0.09 0.005 0.0125" material="metal"/>
      <geom name="container_wall_right" class="static" pos="0 -0.085 0.0225" size="0.09 0.005 0.0125" material="metal"/>
    </body>

    <!-- Blocks (CALVIN sizes): red 5.6x4x4 cm, blue 4x4x4 cm, pink 8x4x4 cm. -->
    <body name="block_red" pos="0.45 0.15 0.02">
      <freejoint name="block_red"/>
      <geom name="block_red" class="block" size="0.028 0.02 0.02" material="red"/>
    </body>
    <body name="block_blue" pos="0.45 0.0 0.02">
      <freejoint name="block_blue"/>
      <geom name="block_blue" class="block" size="0.02 0.02 0.02" material="blue"/>
    </body>
    <body name="block_pink" pos="0.47 -0.06 0.02">
      <freejoint name="block_pink"/>
      <geom name="block_pink" class="block" size="0.04 0.02 0.02" material="pink"/>
    </body>

    <!-- Static camera high over the far edge of the table, facing the robot (calibration in sim/cameras.py). -->
    <camera name="static" pos="1.15 0 1.05" xyaxes="0 1 0 -0.821 0 0.571" fovy="45"/>
  </worldbody>
</mujoco>
