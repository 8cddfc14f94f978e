<!--
  Held-out (hand-made): a zig-zag corridor of three staggered walls; the robot must go up,
  down and up again to reach the goal on the same side of the arena as the start.
-->
<mujoco model="hand_zigzag">
  <default>
    <default class="wall">
      <geom type="box" rgba="0.55 0.57 0.62 1"/>
    </default>
    <default class="obstacle">
      <geom type="box" rgba="0.78 0.22 0.2 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.92 0.92 0.9" rgb2="0.85 0.85 0.83"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>

  <worldbody>
    <light name="sun" pos="5 5 8" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="5 5 0" size="5 5 0.05" material="grid"/>
    <geom name="wall_south" class="wall" pos="5 -0.05 0.25" size="5.1 0.05 0.25"/>
    <geom name="wall_north" class="wall" pos="5 10.05 0.25" size="5.1 0.05 0.25"/>
    <geom name="wall_west" class="wall" pos="-0.05 5 0.25" size="0.05 5 0.25"/>
    <geom name="wall_east" class="wall" pos="10.05 5 0.25" size="0.05 5 0.25"/>

    <geom name="zig_1" class="wall" pos="3 3.5 0.25" size="0.05 3.5 0.25"/>
    <geom name="zig_2" class="wall" pos="5.5 6.5 0.25" size="0.05 3.5 0.25"/>
    <geom name="zig_3" class="wall" pos="8 3.5 0.25" size="0.05 3.5 0.25"/>

    <site name="start" pos="1 1 0" euler="0 0 90" type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>
    <site name="goal" pos="9 1 0" size="0.3 0.005" type="cylinder" rgba="0.1 0.8 0.2 0.6"/>
  </worldbody>
</mujoco>
