<!--
  Held-out (hand-made): the goal sits in a pocket closed on the two sides that face the
  start (south and west); it is entered from the north or the east.
-->
<mujoco model="hand_pocket">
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

    <geom name="pocket_south" class="wall" pos="7 6.3 0.25" size="0.85 0.05 0.25"/>
    <geom name="pocket_west" class="wall" pos="6.2 7 0.25" size="0.05 0.75 0.25"/>
    <geom name="crate_1" class="obstacle" pos="3.5 3 0.25" size="0.4 0.4 0.25" euler="0 0 20"/>
    <geom name="crate_2" class="obstacle" pos="4.5 6.5 0.25" size="0.35 0.35 0.25"/>

    <site name="start" pos="1 1 0" euler="0 0 45" type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>
    <site name="goal" pos="7 7 0" size="0.3 0.005" type="cylinder" rgba="0.1 0.8 0.2 0.6"/>
  </worldbody>
</mujoco>
