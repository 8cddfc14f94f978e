<!--
  Paper sec. 4.2, first phase: 10 obstacles and one target in an unknown arena
  (the PSO-ELM experiment with 70 particles, Fig. 9).  The paper places them at random and
  gives no coordinates; this is one fixed draw in a 10 x 10 m arena, start lower left.
-->
<mujoco model="paper_pso10">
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

    <geom name="obstacle_01" class="obstacle" pos="2.6 3.2 0.25" size="0.35 0.35 0.25"/>
    <geom name="obstacle_02" class="obstacle" pos="4 1.8 0.25" size="0.35 0.35 0.25" euler="0 0 20"/>
    <geom name="obstacle_03" class="obstacle" pos="3.8 5 0.25" size="0.35 0.35 0.25"/>
    <geom name="obstacle_04" class="obstacle" pos="5.6 3.6 0.25" size="0.35 0.35 0.25" euler="0 0 45"/>
    <geom name="obstacle_05" class="obstacle" pos="6.8 1.6 0.25" size="0.35 0.35 0.25"/>
    <geom name="obstacle_06" class="obstacle" pos="2 6.8 0.25" size="0.35 0.35 0.25" euler="0 0 30"/>
    <geom name="obstacle_07" class="obstacle" pos="5.2 7 0.25" size="0.35 0.35 0.25"/>
    <geom name="obstacle_08" class="obstacle" pos="7.2 5.6 0.25" size="0.35 0.35 0.25" euler="0 0 15"/>
    <geom name="obstacle_09" class="obstacle" pos="8.6 3.8 0.25" size="0.35 0.35 0.25"/>
    <geom name="obstacle_10" class="obstacle" pos="6.4 8.8 0.25" size="0.35 0.35 0.25"/>

    <site name="start" pos="1 1 0" euler="0 0 45" type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>
    <site name="goal" pos="8.8 8.6 0" size="0.3 0.005" type="cylinder" rgba="0.1 0.8 0.2 0.6"/>
  </worldbody>
</mujoco>
