<!--
  One GRITS-like differential-drive robot (Robotarium), and nothing else.

  The body "chassis" carries the free joint; its origin lies on the floor, under the middle of the wheel axle, with
  +x pointing forward. Two hinge wheels (radius 0.016 m) sit on an axle of 0.105 m and are driven by velocity
  actuators "left" and "right" limited to +-12.5 rad/s (0.2 m/s at the rim). Two passive casters, front and back,
  touch the floor with frictionless contacts (condim 1 with a higher contact priority than the floor), so they slide
  and the wheels alone carry the traction. Wheels collide through a sphere (one contact point on the floor), the
  chassis through its cylinder (other chassis and the walls only).

  Contact bits: contype/conaffinity 2 = touches the floor, 4 = touches other chassis and walls.
-->
<mujoco model="grits">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="grits">
      <geom contype="0" conaffinity="0" group="2"/>
      <default class="chassis">
        <geom type="cylinder" size="0.055 0.015" pos="0 0 0.027" contype="4" conaffinity="4" condim="3"
          friction="0.5" mass="0.25" rgba="0.15 0.15 0.17 1" group="1"/>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="0 1 0" damping="1e-5" armature="1e-4"/>
        <geom type="sphere" size="0.016" contype="2" conaffinity="0" condim="3" friction="1.0 0.005 0.0001"
          mass="0.01" group="3"/>
        <default class="wheel_visual">
          <geom type="cylinder" size="0.016 0.003" zaxis="0 1 0" contype="0" conaffinity="0" mass="0"
            rgba="0.05 0.05 0.05 1" group="1"/>
        </default>
      </default>
      <default class="caster">
        <geom type="sphere" size="0.006" contype="2" conaffinity="0" condim="1" priority="1" mass="0.005"
          rgba="0.6 0.6 0.6 1" group="1"/>
      </default>
      <default class="drive">
        <velocity kv="0.02" ctrlrange="-12.5 12.5" forcerange="-0.1 0.1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" childclass="grits">
      <freejoint name="root"/>
      <geom name="chassis" class="chassis"/>
      <geom name="front_marker" type="box" size="0.012 0.004 0.0005" pos="0.038 0 0.0425" mass="0"
        rgba="0.95 0.75 0.1 1" group="1"/>
      <geom name="front_caster" class="caster" pos="0.04 0 0.006"/>
      <geom name="back_caster" class="caster" pos="-0.04 0 0.006"/>
      <body name="left_wheel" pos="0 0.0525 0.016">
        <joint name="left" class="wheel"/>
        <geom name="left_wheel" class="wheel"/>
        <geom name="left_tyre" class="wheel_visual"/>
      </body>
      <body name="right_wheel" pos="0 -0.0525 0.016">
        <joint name="right" class="wheel"/>
        <geom name="right_wheel" class="wheel"/>
        <geom name="right_tyre" class="wheel_visual"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="left" class="drive" joint="left"/>
    <velocity name="right" class="drive" joint="right"/>
  </actuator>
</mujoco>
