<!-- KUKA LBR iiwa 14 R820 for jaxtoss, written from the reference setup facts (shared/reference/setup.md).
     Frames: body linkN is the URDF link N frame (joint N at its origin, axis z);
     body "tool" is the flange frame (fixed on link 7); site "tool" is the pad face,
     0.115 m beyond the flange along its z axis. Collision geoms are primitives:
     capsules for the links (contype 2: no self-collision, they touch objects whose
     conaffinity has bit 2) and a box pad (contype 4). Joint damping 0.5 Nm s/rad and armature
     0.1 kg m^2 are our assumptions (not in the reference). Velocity and acceleration limits live in
     <custom>: dq_max is KUKA's, ddq_max is an assumption (see jaxtoss/robot/arm.py). -->
<mujoco model="iiwa14">
  <compiler angle="radian" autolimits="true"/>
  <option jacobian="sparse"/>
  <default>
    <default class="iiwa14">
      <joint axis="0 0 1" damping="0.5" armature="0.1"/>
      <geom type="capsule" contype="2" conaffinity="0" rgba="0.95 0.5 0.1 1"/>
      <site size="0.01" rgba="1 0 0 1" group="4"/>
    </default>
  </default>
  <custom>
    <text name="model" data="iiwa14"/>
    <numeric name="dq_max" data="1.4835 1.4835 1.7453 1.309 2.2689 2.3562 2.3562"/>
    <numeric name="ddq_max" data="10 10 10 10 15 15 20"/>
  </custom>
  <worldbody>
    <body name="link0" childclass="iiwa14">
      <inertial pos="-0.1 0 0.07" mass="5" diaginertia="0.05 0.06 0.03"/>
      <geom name="link0" fromto="0 0 0.03 0 0 0.1275" size="0.09" rgba="0.3 0.3 0.3 1"/>
      <!-- joint 1: origin xyz 0 0 0.1575, rpy 0 0 0 -->
      <body name="link1" pos="0 0 0.1575" quat="1 0 0 0">
        <inertial pos="0 -0.03 0.12" mass="4" diaginertia="0.1 0.09 0.02"/>
        <joint name="joint1" range="-2.9671 2.9671" actuatorfrcrange="-320 320"/>
        <geom name="link1" fromto="0 0 0 0 0 0.2025" size="0.075"/>
        <!-- joint 2: origin xyz 0 0 0.2025, rpy pi/2 0 pi -->
        <body name="link2" pos="0 0 0.2025" quat="0 0 0.7071067811865475 0.7071067811865476">
          <inertial pos="0.0003 0.059 0.042" mass="4" diaginertia="0.05 0.018 0.044"/>
          <joint name="joint2" range="-2.0944 2.0944" actuatorfrcrange="-320 320"/>
          <geom name="link2" fromto="0 0 0 0 0.2045 0" size="0.075"/>
          <!-- joint 3: origin xyz 0 0.2045 0, rpy pi/2 0 pi -->
          <body name="link3" pos="0 0.2045 0" quat="0 0 0.7071067811865475 0.7071067811865476">
            <inertial pos="0 0.03 0.13" mass="3" diaginertia="0.08 0.075 0.01"/>
            <joint name="joint3" range="-2.9671 2.9671" actuatorfrcrange="-176 176"/>
            <geom name="link3" fromto="0 0 0 0 0 0.2155" size="0.07"/>
            <!-- joint 4: origin xyz 0 0 0.2155, rpy pi/2 0 0 -->
            <body name="link4" pos="0 0 0.2155" quat="0.7071067811865476 0.7071067811865475 0 0">
              <inertial pos="0 0.067 0.034" mass="2.7" diaginertia="0.03 0.01 0.029"/>
              <joint name="joint4" range="-2.0944 2.0944" actuatorfrcrange="-176 176"/>
              <geom name="link4" fromto="0 0 0 0 0.1845 0" size="0.07"/>
              <!-- joint 5: origin xyz 0 0.1845 0, rpy -pi/2 pi 0 -->
              <body name="link5" pos="0 0.1845 0" quat="0 0 0.7071067811865476 0.7071067811865475">
                <inertial pos="0.0001 0.021 0.076" mass="1.7" diaginertia="0.02 0.018 0.005"/>
                <joint name="joint5" range="-2.9671 2.9671" actuatorfrcrange="-110 110"/>
                <geom name="link5" fromto="0 0 0 0 0 0.2155" size="0.065"/>
                <!-- joint 6: origin xyz 0 0 0.2155, rpy pi/2 0 0 -->
                <body name="link6" pos="0 0 0.2155" quat="0.7071067811865476 0.7071067811865475 0 0">
                  <inertial pos="0 0.0006 0.0004" mass="1.8" diaginertia="0.005 0.0036 0.0047"/>
                  <joint name="joint6" range="-2.0944 2.0944" actuatorfrcrange="-40 40"/>
                  <geom name="link6" fromto="0 0 0 0 0.081 0" size="0.06"/>
                  <!-- joint 7: origin xyz 0 0.081 0, rpy -pi/2 pi 0 -->
                  <body name="link7" pos="0 0.081 0" quat="0 0 0.7071067811865476 0.7071067811865475">
                    <inertial pos="0 0 0.02" mass="0.3" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" range="-3.0543 3.0543" actuatorfrcrange="-40 40"/>
                    <geom name="link7" fromto="0 0 0 0 0 0.0662" size="0.05"/>
                    <!-- flange: 0.045 + 0.0212 m beyond link 7; tool: 0.2 kg, centre of mass 0.035 m out -->
                    <body name="tool" pos="0 0 0.0662">
                      <inertial pos="0 0 0.035" mass="0.2" diaginertia="0.0002 0.0002 0.0001"/>
                      <site name="flange"/>
                      <geom name="tool_stem" fromto="0 0 0 0 0 0.09" size="0.03" rgba="0.6 0.6 0.6 1"/>
                      <geom name="pad" type="box" pos="0 0 0.1075" size="0.06 0.06 0.0075" contype="4" friction="1.5 0.02 0.002" rgba="0.1 0.1 0.1 1"/>
                      <site name="tool" pos="0 0 0.115"/>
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
  <actuator>
    <motor name="actuator1" joint="joint1" ctrlrange="-320 320"/>
    <motor name="actuator2" joint="joint2" ctrlrange="-320 320"/>
    <motor name="actuator3" joint="joint3" ctrlrange="-176 176"/>
    <motor name="actuator4" joint="joint4" ctrlrange="-176 176"/>
    <motor name="actuator5" joint="joint5" ctrlrange="-110 110"/>
    <motor name="actuator6" joint="joint6" ctrlrange="-40 40"/>
    <motor name="actuator7" joint="joint7" ctrlrange="-40 40"/>
  </actuator>
</mujoco>
