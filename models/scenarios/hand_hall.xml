<!--
  Held-out (hand-made): a 20 x 12 m hall with a few pillars and crates; the goal is in the
  far corner, 20 m from the start.
-->
<mujoco model="hand_hall">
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
    <light name="sun" pos="10 6 8" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" pos="10 6 0" size="10 6 0.05" material="grid"/>
    <geom name="wall_south" class="wall" pos="10 -0.05 0.25" size="10.1 0.05 0.25"/>
    <geom name="wall_north" class="wall" pos="10 12.05 0.25" size="10.1 0.05 0.25"/>
    <geom name="wall_west" class="wall" pos="-0.05 6 0.25" size="0.05 6 0.25"/>
    <geom name="wall_east" class="wall" pos="20.05 6 0.25" size="0.05 6 0.25"/>

    <geom name="pillar_1" class="obstacle" pos="5 3 0.25" size="0.3 0.3 0.25"/>
    <geom name="pillar_2" class="obstacle" pos="5 9 0.25" size="0.3 0.3 0.25"/>
    <geom name="pillar_3" class="obstacle" pos="10 6 0.25" size="0.3 0.3 0.25"/>
    <geom name="pillar_4" class="obstacle" pos="15 3 0.25" size="0.3 0.3 0.25"/>
    <geom name="pillar_5" class="obstacle" pos="15 9 0.25" size="0.3 0.3 0.25"/>
    <geom name="crate_1" class="obstacle" pos="8 4.5 0.25" size="0.6 0.4 0.25" euler="0 0 15"/>
    <geom name="crate_2" class="obstacle" pos="12.5 8 0.25" size="0.5 0.5 0.25" euler="0 0 40"/>
    <geom name="crate_3" class="obstacle" pos="17 8.5 0.25" size="0.7 0.3 0.25"/>

    <site name="start" pos="1 1 0" euler="0 0 30" type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>
    <site name="goal" pos="19 11 0" size="0.3 0.005" type="cylinder" rgba="0.1 0.8 0.2 0.6"/>
  </worldbody>
</mujoco>
