<!-- Dual-arm toss scene for jaxtoss (facts: the reference setup facts (shared/reference/setup.md), "Frames", "Objects").

World frame = dual-arm frame: origin midway between the two bases at base height, x forward
(towards the conveyor), z up; the bases stand on a 0.75 m table, so the floor is at z = -0.75.

* Arms: the left arm (base at y = +0.51) is an iiwa 7 and the right one (y = -0.51) an iiwa 14,
  as in the authors' lab. This is a choice: jaxtoss.robot.scene_xml(left=..., right=...) (and
  configs/robot/default.yaml) swap them or move the bases by editing the frames "left_base" /
  "right_base" and the assets "left_arm" / "right_arm" below. Each arm is attached from its own
  MJCF with the prefix "left/" or "right/" on every name (left/joint1, right/tool, ...); the
  qpos layout is [left arm (7), right arm (7), box free joint (7), tray slide (1)]; the
  actuators are [belt, left/actuator1..7, right/actuator1..7] (look them up by name).
* Box: the 0.26 m / 1.9 kg box of the paper's trials, a free body resting on a pallet in front
  of the robot. Its centre starts at (0.42, 0, 0.23): within reach of both pads (held on its
  +-y faces) and clear of the conveyor (the issue suggested x ~ 0.55, but a 0.26 m box there
  would overlap the belt, whose near edge is at x = 0.58). Pallet top at z = 0.10 (our choice).
  solref "0.005 1" limits impact penetration (mjx-notes).
* Conveyor: a belt along y at x = 0.75 (0.34 m wide, top at z = 0.23) carrying a 0.40 (along y)
  x 0.30 (along x) tray on a slide joint driven by a velocity actuator (kv 2000, mjx-notes: a
  mocap tray does not carry boxes). The tray body frame is the centre of its landing surface,
  at (0.75, y, 0.25) with y = the slide's qpos: the paper's target point. Keyframe "start" puts
  the tray at y = 2.0, where the paper's trials began (Fig. 16). Rims 0.02 m high (our choice).
* Grasp: the weld equality "grasp" (box to the left pad's tool body) starts inactive; the
  simulator switches it on when the controller holds the box, with the relative pose measured at
  that moment written into eq_data ([3:6] box position in the tool frame, [6:10] quaternion),
  and off at the release (jaxtoss.sim.scene).
* Drag: air density 0 here; the paper's drag (Eq. 7) is applied by the simulator to the flying
  box as an external force (jaxtoss.sim.drag).
* Collision bits: contype/conaffinity 1 = environment and objects, 2 = arm link capsules
  (no self-collision), 4 = pads. The box (conaffinity 7) touches all of them; set it to 5 to
  drop link-box contacts (cheaper in MJX). Only primitive geoms; no cylinder (MJX has no
  cylinder-box collision).
-->
<mujoco model="jaxtoss_dual_arm">
  <compiler angle="radian" autolimits="true"/>
  <!-- 2.5 ms divides the 5 ms control period (2 physics steps per tick); the box's contact
       timeconst (solref 0.005) is 2 steps, MuJoCo's lower bound. Solver iterations are few but
       >= 2 (mjx-notes: 1 gives wrong physics); the same model runs in MuJoCo C and MJX. -->
  <option timestep="0.0025" integrator="implicitfast" jacobian="sparse" iterations="8" ls_iterations="8"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>
  <asset>
    <model name="left_arm" file="iiwa7.xml"/>
    <model name="right_arm" file="iiwa14.xml"/>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.35 0.38 0.42" rgb2="0.25 0.28 0.32"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>
  <default>
    <default class="env">
      <geom type="box" contype="1" conaffinity="1" rgba="0.55 0.5 0.45 1"/>
    </default>
  </default>
  <worldbody>
    <light name="top" pos="0.3 0 2.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.1" pos="0 0 -0.75" material="grid" contype="1" conaffinity="1"/>
    <geom name="table" class="env" pos="-0.025 0 -0.375" size="0.225 0.85 0.375" rgba="0.4 0.4 0.45 1"/>
    <frame name="left_base" pos="0 0.51 0">
      <attach model="left_arm" body="link0" prefix="left/"/>
    </frame>
    <frame name="right_base" pos="0 -0.51 0">
      <attach model="right_arm" body="link0" prefix="right/"/>
    </frame>
    <!-- pallet: top surface at z = 0.10 -->
    <geom name="pallet" class="env" pos="0.42 0 -0.325" size="0.14 0.2 0.425" rgba="0.6 0.45 0.25 1"/>
    <body name="box" pos="0.42 0 0.23">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.13 0.13 0.13" mass="1.9" contype="1" conaffinity="7" solref="0.005 1" friction="1 0.01 0.001" rgba="0.75 0.6 0.4 1"/>
      <site name="box_center" size="0.01"/>
    </body>
    <!-- conveyor belt along y: top surface at z = 0.23 -->
    <geom name="belt" class="env" pos="0.75 0 0.215" size="0.17 3 0.015" rgba="0.15 0.15 0.15 1"/>
    <body name="tray" pos="0.75 0 0.25">
      <joint name="tray_slide" type="slide" axis="0 1 0" range="-3 3" damping="0"/>
      <inertial pos="0 0 -0.01" mass="1" diaginertia="0.02 0.01 0.03"/>
      <geom name="tray_floor" class="env" pos="0 0 -0.01" size="0.15 0.2 0.01" rgba="0.2 0.45 0.7 1"/>
      <geom name="tray_rim_px" class="env" pos="0.145 0 0.01" size="0.005 0.2 0.01" rgba="0.2 0.45 0.7 1"/>
      <geom name="tray_rim_nx" class="env" pos="-0.145 0 0.01" size="0.005 0.2 0.01" rgba="0.2 0.45 0.7 1"/>
      <geom name="tray_rim_py" class="env" pos="0 0.195 0.01" size="0.14 0.005 0.01" rgba="0.2 0.45 0.7 1"/>
      <geom name="tray_rim_ny" class="env" pos="0 -0.195 0.01" size="0.14 0.005 0.01" rgba="0.2 0.45 0.7 1"/>
      <site name="target" size="0.01" rgba="0 1 0 1"/>
    </body>
  </worldbody>
  <contact>
    <!-- the tray rides on its slide joint, not on the belt -->
    <exclude body1="tray" body2="world"/>
  </contact>
  <equality>
    <!-- box held by the left pad: on at grasp, off at release (eq_active, per episode) -->
    <weld name="grasp" body1="left/tool" body2="box" active="false" relpose="0 0 0 1 0 0 0"/>
  </equality>
  <actuator>
    <velocity name="belt" joint="tray_slide" kv="2000" ctrlrange="-1.5 1.5"/>
  </actuator>
  <keyframe>
    <!-- arms upright, box on the pallet, tray at y = 2.0 -->
    <key name="start" qpos="0 0 0 0 0 0 0  0 0 0 0 0 0 0  0.42 0 0.23 1 0 0 0  2.0"/>
  </keyframe>
</mujoco>
