<!--
  The Robotarium-like arena, whatever its size and grid: the floor, lights, cameras (placed for the default
  3.2 m x 2.0 m arena, x in [-1.6, 1.6] m, y in [-1, 1] m) and the leader. robotherd.testbed adds, through
  mujoco.MjSpec, what depends on the arena (robotherd.arena.ArenaGrid): low walls just outside it, the projected cell
  tints and grid lines of its R x C cells (numbered row-major from the top-left), the visible floor's size and the
  cameras' height; and the robots, one copy of robot.xml each with the name prefixes robot0/ robot1/ ...

  Projected (visual only, contype=conaffinity=0): the cell tints, the grid lines and the leader disc (a mocap body;
  its rgba is switched in code, red on Stay, blue while moving).
-->
<mujoco model="robotherd arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0066" integrator="implicitfast" cone="pyramidal"/>

  <visual>
    <global offwidth="1920" offheight="1080" azimuth="90" elevation="-60"/>
    <quality shadowsize="4096"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.25 0.25 0.25" specular="0.05 0.05 0.05"/>
  </visual>

  <asset>
    <material name="floor" rgba="0.82 0.82 0.8 1" specular="0.1"/>
    <!-- Projected light is matte: no specular highlight may wash out the cell tints. -->
    <material name="projection" specular="0" shininess="0"/>
  </asset>

  <default>
    <default class="projection">
      <geom type="box" contype="0" conaffinity="0" group="1" material="projection"/>
      <default class="cell">
        <geom size="0.8 0.5 0.0002"/>
      </default>
      <default class="line">
        <geom rgba="0.1 0.1 0.1 1"/>
      </default>
    </default>
    <default class="wall">
      <geom type="box" contype="0" conaffinity="4" condim="3" friction="0.5" rgba="0.35 0.35 0.4 1"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="0 -1 3" dir="0 0.3 -1" diffuse="0.3 0.3 0.3" specular="0.1 0.1 0.1" castshadow="true"/>
    <light name="fill" pos="0 1.5 2.5" dir="0 -0.4 -1" diffuse="0.15 0.15 0.15" specular="0.05 0.05 0.05" castshadow="false"/>

    <!-- Floor: contact bit 2 (wheels and casters). The physical floor is a plane in group 3 (not drawn): MuJoCo draws a plane as a fine grid of quads, which
      costs software GL more than the rest of the scene together; the box "floor_visual" (after the cells, so that
      the depth test discards it under them) is what a camera sees. -->
    <geom name="floor" type="plane" size="0 0 0.05" group="3" contype="0" conaffinity="2"
      condim="3" friction="1.0 0.005 0.0001"/>

    <!-- The walls (contact bit 4, chassis), just outside the arena, the projected cell tints and the grid lines
      are added by robotherd.testbed for the arena's size and grid (classes "wall", "cell", "line"). -->

    <!-- The floor as cameras see it (the physical plane "floor" is not drawn). -->
    <geom name="floor_visual" type="box" size="2.2 1.6 0.001" pos="0 0 -0.001" material="floor" contype="0"
      conaffinity="0" group="1"/>

    <!-- The projected leader: a disc that robots drive over. -->
    <body name="leader" mocap="true" pos="0 0 0">
      <geom name="leader" type="cylinder" size="0.09 0.0006" pos="0 0 0.0008" contype="0" conaffinity="0"
        group="1" rgba="0.2 0.35 0.95 0.85"/>
    </body>

    <!-- Top-down: the 3.2 m x 2.0 m arena plus a margin fills a 16:9 frame (1280x720). -->
    <camera name="top" pos="0 0 2.75" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <camera name="perspective" pos="0 -2.9 2.1" xyaxes="1 0 0 0 0.6 0.8" fovy="45"/>
  </worldbody>
</mujoco>
