<!--
  qoselm-mj differential-drive robot.

  A disc-shaped base (radius 0.15 m) on two driven wheels and two passive ball casters,
  with a horizontal fan of rangefinders on a short mast.  The root body carries a free
  joint: the robot really rolls on its wheels (wheel-floor contact, no kinematic shortcut).

  Frame: x forward, y left, z up; the wheel axle is the y axis through the origin.
  Wheel radius 0.04 m, wheel separation 0.20 m (half-track 0.10 m).
  Actuation: one velocity servo per wheel; the action is the two wheel angular velocities
  in rad/s, bounded to +-15 rad/s (0.6 m/s at the rim).

  The scenario loader attaches this file to an arena with the prefix "robot/" and may
  replace the 16 rangefinders below with another fan (beam count and field of view are
  load options), so the sites here are the default fan written out: beam k points at
  yaw = -180 + 22.5 k degrees (k = 0..15).
-->
<mujoco model="diffdrive_robot">
  <compiler angle="degree" autolimits="true"/>

  <option timestep="0.005" integrator="implicitfast"/>

  <default>
    <default class="robot">
      <geom contype="1" conaffinity="1" condim="3" friction="1.2 0.005 0.0001"/>
      <joint damping="0" armature="0.005" frictionloss="0"/>
      <site group="4" rgba="1 0.6 0 1"/>

      <default class="chassis">
        <geom type="cylinder" rgba="0.15 0.35 0.75 1"/>
      </default>
      <default class="mast">
        <geom type="cylinder" size="0.03 0.03" rgba="0.2 0.2 0.2 1"/>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="0 1 0"/>
        <!-- Sphere collider: one contact point under the axle, no scrub when spinning
             (a capsule's two contact points fight each other and make the base rock),
             and no sharp rim to catch on box edges.  The cylinder is visual only. -->
        <geom type="sphere" size="0.04" rgba="0.1 0.1 0.1 1" mass="0.12"/>
        <default class="wheel_visual">
          <geom type="cylinder" size="0.04 0.012" contype="0" conaffinity="0" group="1"
                mass="0" rgba="0.15 0.15 0.15 1"/>
        </default>
      </default>
      <default class="caster">
        <!-- Frictionless ball casters: condim 1 is normal force only; priority makes the
             caster, not the floor, decide the contact parameters. -->
        <geom type="sphere" size="0.02" condim="1" priority="1" friction="0 0 0" rgba="0.7 0.7 0.7 1"
              mass="0.02"/>
      </default>
      <default class="rangefinder">
        <site type="sphere" size="0.005" pos="0 0 0.13"/>
      </default>
      <default class="wheel_motor">
        <velocity kv="1.0" ctrlrange="-15 15" forcerange="-0.6 0.6"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 0.04" childclass="robot">
      <freejoint name="root"/>
      <!-- Centre of mass over the axle: the weight rests on the wheels, the rear caster
           only steadies the pitch (a CoM behind the axle let the wheels lift in fast
           reversals). -->
      <inertial pos="0 0 0.03" mass="2.0" diaginertia="0.012 0.012 0.02"/>
      <!-- The base disc is the robot's footprint for the planner and the collision test. -->
      <geom name="base" class="chassis" size="0.15 0.03" pos="0 0 0.04" mass="0"/>
      <geom name="mast" class="mast" pos="0 0 0.10" mass="0"/>
      <geom name="nose" type="box" size="0.02 0.03 0.004" pos="0.11 0 0.074" mass="0"
            contype="0" conaffinity="0" rgba="1 0.85 0.1 1"/>
      <!-- Rear caster touches the floor; the front one rides 3 mm above it (anti-tip). -->
      <geom name="caster_rear" class="caster" pos="-0.11 0 -0.02"/>
      <geom name="caster_front" class="caster" pos="0.11 0 -0.017"/>

      <body name="wheel_left" pos="0 0.1 0">
        <joint name="wheel_left" class="wheel"/>
        <geom name="wheel_left" class="wheel"/>
        <geom name="wheel_left_visual" class="wheel_visual" euler="90 0 0"/>
      </body>
      <body name="wheel_right" pos="0 -0.1 0">
        <joint name="wheel_right" class="wheel"/>
        <geom name="wheel_right" class="wheel"/>
        <geom name="wheel_right_visual" class="wheel_visual" euler="90 0 0"/>
      </body>

      <site name="rangefinder_00" class="rangefinder" zaxis="-1.000000 -0.000000 0"/>
      <site name="rangefinder_01" class="rangefinder" zaxis="-0.923880 -0.382683 0"/>
      <site name="rangefinder_02" class="rangefinder" zaxis="-0.707107 -0.707107 0"/>
      <site name="rangefinder_03" class="rangefinder" zaxis="-0.382683 -0.923880 0"/>
      <site name="rangefinder_04" class="rangefinder" zaxis="0.000000 -1.000000 0"/>
      <site name="rangefinder_05" class="rangefinder" zaxis="0.382683 -0.923880 0"/>
      <site name="rangefinder_06" class="rangefinder" zaxis="0.707107 -0.707107 0"/>
      <site name="rangefinder_07" class="rangefinder" zaxis="0.923880 -0.382683 0"/>
      <site name="rangefinder_08" class="rangefinder" zaxis="1.000000 0.000000 0"/>
      <site name="rangefinder_09" class="rangefinder" zaxis="0.923880 0.382683 0"/>
      <site name="rangefinder_10" class="rangefinder" zaxis="0.707107 0.707107 0"/>
      <site name="rangefinder_11" class="rangefinder" zaxis="0.382683 0.923880 0"/>
      <site name="rangefinder_12" class="rangefinder" zaxis="0.000000 1.000000 0"/>
      <site name="rangefinder_13" class="rangefinder" zaxis="-0.382683 0.923880 0"/>
      <site name="rangefinder_14" class="rangefinder" zaxis="-0.707107 0.707107 0"/>
      <site name="rangefinder_15" class="rangefinder" zaxis="-0.923880 0.382683 0"/>
    </body>
  </worldbody>

  <actuator>
    <velocity name="wheel_left" class="wheel_motor" joint="wheel_left"/>
    <velocity name="wheel_right" class="wheel_motor" joint="wheel_right"/>
  </actuator>

  <sensor>
    <rangefinder name="rangefinder_00" site="rangefinder_00" cutoff="4"/>
    <rangefinder name="rangefinder_01" site="rangefinder_01" cutoff="4"/>
    <rangefinder name="rangefinder_02" site="rangefinder_02" cutoff="4"/>
    <rangefinder name="rangefinder_03" site="rangefinder_03" cutoff="4"/>
    <rangefinder name="rangefinder_04" site="rangefinder_04" cutoff="4"/>
    <rangefinder name="rangefinder_05" site="rangefinder_05" cutoff="4"/>
    <rangefinder name="rangefinder_06" site="rangefinder_06" cutoff="4"/>
    <rangefinder name="rangefinder_07" site="rangefinder_07" cutoff="4"/>
    <rangefinder name="rangefinder_08" site="rangefinder_08" cutoff="4"/>
    <rangefinder name="rangefinder_09" site="rangefinder_09" cutoff="4"/>
    <rangefinder name="rangefinder_10" site="rangefinder_10" cutoff="4"/>
    <rangefinder name="rangefinder_11" site="rangefinder_11" cutoff="4"/>
    <rangefinder name="rangefinder_12" site="rangefinder_12" cutoff="4"/>
    <rangefinder name="rangefinder_13" site="rangefinder_13" cutoff="4"/>
    <rangefinder name="rangefinder_14" site="rangefinder_14" cutoff="4"/>
    <rangefinder name="rangefinder_15" site="rangefinder_15" cutoff="4"/>
  </sensor>
</mujoco>
