<!--
  Held-out (hand-made): 28 small boxes (half-sizes 0.12-0.25 m) at random yaw spread over
  the whole arena, at least 0.45 m apart (numpy default_rng(4)); start and goal in
  opposite corners.
-->
<mujoco model="hand_clutter">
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

    <geom name="crate_01" class="obstacle" pos="8.72 5.1 0.25" size="0.25 0.13 0.25" euler="0 0 55"/>
    <geom name="crate_02" class="obstacle" pos="3.96 7.54 0.25" size="0.14 0.23 0.25" euler="0 0 49"/>
    <geom name="crate_03" class="obstacle" pos="3.91 8.94 0.25" size="0.24 0.14 0.25" euler="0 0 55"/>
    <geom name="crate_04" class="obstacle" pos="6.72 8.72 0.25" size="0.21 0.14 0.25" euler="0 0 45"/>
    <geom name="crate_05" class="obstacle" pos="4.95 5 0.25" size="0.24 0.17 0.25" euler="0 0 20"/>
    <geom name="crate_06" class="obstacle" pos="5.19 6.19 0.25" size="0.24 0.2 0.25" euler="0 0 24"/>
    <geom name="crate_07" class="obstacle" pos="6.62 7.27 0.25" size="0.14 0.18 0.25" euler="0 0 33"/>
    <geom name="crate_08" class="obstacle" pos="2.23 2.66 0.25" size="0.25 0.23 0.25" euler="0 0 34"/>
    <geom name="crate_09" class="obstacle" pos="7.01 1.15 0.25" size="0.24 0.19 0.25" euler="0 0 74"/>
    <geom name="crate_10" class="obstacle" pos="3.12 3.96 0.25" size="0.17 0.25 0.25" euler="0 0 39"/>
    <geom name="crate_11" class="obstacle" pos="5 8.83 0.25" size="0.24 0.17 0.25" euler="0 0 28"/>
    <geom name="crate_12" class="obstacle" pos="2.76 1.46 0.25" size="0.22 0.2 0.25" euler="0 0 21"/>
    <geom name="crate_13" class="obstacle" pos="5.05 1.4 0.25" size="0.21 0.19 0.25" euler="0 0 63"/>
    <geom name="crate_14" class="obstacle" pos="1.54 6.22 0.25" size="0.17 0.18 0.25" euler="0 0 30"/>
    <geom name="crate_15" class="obstacle" pos="6.13 5.57 0.25" size="0.2 0.13 0.25" euler="0 0 20"/>
    <geom name="crate_16" class="obstacle" pos="1.4 4.02 0.25" size="0.18 0.13 0.25" euler="0 0 60"/>
    <geom name="crate_17" class="obstacle" pos="5.09 3.99 0.25" size="0.22 0.14 0.25" euler="0 0 26"/>
    <geom name="crate_18" class="obstacle" pos="3.86 5.42 0.25" size="0.23 0.16 0.25" euler="0 0 67"/>
    <geom name="crate_19" class="obstacle" pos="2.83 8.89 0.25" size="0.15 0.19 0.25" euler="0 0 75"/>
    <geom name="crate_20" class="obstacle" pos="9.1 6.73 0.25" size="0.23 0.17 0.25" euler="0 0 68"/>
    <geom name="crate_21" class="obstacle" pos="1.36 8.57 0.25" size="0.21 0.16 0.25" euler="0 0 58"/>
    <geom name="crate_22" class="obstacle" pos="7.39 6.08 0.25" size="0.24 0.17 0.25" euler="0 0 29"/>
    <geom name="crate_23" class="obstacle" pos="3.92 3.17 0.25" size="0.18 0.22 0.25" euler="0 0 79"/>
    <geom name="crate_24" class="obstacle" pos="8.64 0.96 0.25" size="0.25 0.14 0.25" euler="0 0 76"/>
    <geom name="crate_25" class="obstacle" pos="7.48 3.92 0.25" size="0.24 0.19 0.25" euler="0 0 85"/>
    <geom name="crate_26" class="obstacle" pos="6.05 2.43 0.25" size="0.21 0.16 0.25" euler="0 0 75"/>
    <geom name="crate_27" class="obstacle" pos="7.66 2.23 0.25" size="0.15 0.25 0.25" euler="0 0 38"/>
    <geom name="crate_28" class="obstacle" pos="2 5.07 0.25" size="0.23 0.17 0.25" euler="0 0 65"/>

    <site name="start" pos="0.8 0.8 0" euler="0 0 40" type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>
    <site name="goal" pos="9.2 9 0" size="0.3 0.005" type="cylinder" rgba="0.1 0.8 0.2 0.6"/>
  </worldbody>
</mujoco>
