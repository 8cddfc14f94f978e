"""The navigation task in the dm_control suite style: a Physics with named accessors and a
base.Task, assembled by `load` from a scenario file and models/robot.xml.

Episode protocol (paper sec. 2.5, Step 5): every episode starts at the scenario's start
pose; a collision (any MuJoCo contact between a robot geom and an obstacle or wall, or the
robot's centre leaving the floor) ends it with discount 0, and the next episode starts at
the start again; entering the goal disc ends it with discount 0 and counts as success; the
time limit cuts it with discount 1.
"""

from __future__ import annotations

import collections
import math
from typing import Mapping, NamedTuple

import mujoco as mj
import numpy as np
from dm_control import mujoco
from dm_control.mujoco import engine as _engine
from dm_control.mujoco.wrapper import core as mjcore
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from . import reward as rw
from .geometry import ClearanceTracker
from .options import ENV_DEFAULTS, EnvOptions
from .robot import (
    DEFAULT_BEAMS,
    DEFAULT_CUTOFF,
    DEFAULT_FOV,
    PREFIX,
    robot_info,
    robot_spec,
)
from .scenario import Scenario, load_scenario

DEFAULT_TIME_LIMIT = ENV_DEFAULTS["time_limit"]  # seconds
DEFAULT_CONTROL_TIMESTEP = ENV_DEFAULTS["control_timestep"]  # seconds: one decision
_CONTACT_CHECK_CLEARANCE = 0.05  # metres


def build_model(scenario: Scenario, n_beams: int = DEFAULT_BEAMS, fov: float = DEFAULT_FOV,
                cutoff: float = DEFAULT_CUTOFF) -> mj.MjModel:
    """Compile the scenario with the robot attached at the start pose (prefix 'robot/')."""
    return build_spec(scenario, n_beams, fov, cutoff).compile()


def build_spec(scenario: Scenario, n_beams: int = DEFAULT_BEAMS, fov: float = DEFAULT_FOV,
               cutoff: float = DEFAULT_CUTOFF) -> mj.MjSpec:
    """The MjSpec that `build_model` compiles: the arena with the robot attached."""
    arena = mj.MjSpec.from_file(str(scenario.path))
    robot = robot_spec(n_beams, fov, cutoff)
    # Physics options are the robot's (they were tuned together); the arena's are ignored.
    arena.option.timestep = robot.option.timestep
    arena.option.integrator = robot.option.integrator
    arena.option.cone = robot.option.cone
    arena.option.impratio = robot.option.impratio
    arena.compiler.autolimits = True
    # Every non-floor geom of the arena is a solid obstacle for the robot.
    for g in arena.geoms:
        if g.type != mj.mjtGeom.mjGEOM_PLANE:
            g.contype = 1
            g.conaffinity = 1
    x, y, yaw = scenario.start
    frame = arena.worldbody.add_frame(pos=[x, y, 0.0],
                                      quat=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    frame.attach_body(robot.body("chassis"), PREFIX, "")
    # A camera for the top-down view and a chase camera behind the robot.
    _add_cameras(arena, scenario)
    return arena


def _add_cameras(spec, scenario):
    xmin, ymin, xmax, ymax = scenario.bounds
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    if not any(c.name == "top" for c in spec.cameras):
        # Height that frames the arena for a 45 degree vertical field of view, 4:3 frame.
        span = max(xmax - xmin, (ymax - ymin) * 4 / 3) / 2 + 0.5
        h = span / math.tan(math.radians(45 * 4 / 3 / 2))
        h = max(h, (ymax - ymin) / 2 / math.tan(math.radians(22.5)) + 0.5)
        spec.worldbody.add_camera(name="top", pos=[cx, cy, h], quat=[1, 0, 0, 0], fovy=45)
    chassis = spec.body(PREFIX + "chassis")
    chassis.add_camera(name="chase", pos=[-1.2, 0, 0.8], xyaxes=[0, -1, 0, 0.55, 0, 0.83],
                       fovy=60, mode=mj.mjtCamLight.mjCAMLIGHT_TRACKCOM)


_SENSOR_OFF = int(mj.mjtDisableBit.mjDSBL_SENSOR)
_RK4 = int(mj.mjtIntegrator.mjINT_RK4)


class Physics(mujoco.Physics):
    """Physics with named accessors for the robot and the arena.

    `step(n)` computes the sensors (the rangefinders) once, at the end of the n physics
    steps of a decision, where they are read: every substep before runs with
    mjDSBL_SENSOR set.  Sensors never act on the dynamics, and the rangefinder is a
    position-stage sensor computed by the last mj_step1 from the final state, so the
    readings (and every qpos, qvel) are bit for bit those of dm_control's step that
    computes them at all n substeps.
    """

    def step(self, nstep: int = 1) -> None:
        m, d = self.model.ptr, self.data.ptr
        flags = m.opt.disableflags
        legacy = self.legacy_step and m.opt.integrator != _RK4
        # dm_control's check_invalid_state, without its generator and Python any(): the
        # warning counters compared as bytes; only a change goes through its checks.
        warnings = self._warnings
        before = warnings.tobytes()
        m.opt.disableflags = flags | _SENSOR_OFF
        try:
            if legacy:  # dm_control's legacy order: finish the step, then mj_step1
                mj.mj_step2(m, d)
                if nstep > 1:
                    mj.mj_step(m, d, nstep - 1)
            elif nstep > 1:
                mj.mj_step(m, d, nstep - 1)
        finally:
            m.opt.disableflags = flags
        if legacy:
            mj.mj_step1(m, d)
        elif self.legacy_step:  # RK4: dm_control's mj_step then mj_step1
            mj.mj_step(m, d, 1)
            mj.mj_step1(m, d)
        else:
            mj.mj_step(m, d, 1)
        if warnings.tobytes() != before:
            self._warned(np.frombuffer(before, warnings.dtype))

    def _warned(self, before) -> None:
        """dm_control's exit check of check_invalid_state for counters that moved from
        `before`: PhysicsError naming the new warnings (a logged warning inside
        suppress_physics_errors)."""
        np.greater(self._warnings, before, out=self._new_warnings)
        if not self._new_warnings.any():
            return
        names = np.compress(self._new_warnings, list(mj.mjtWarning.__members__))
        message = _engine._INVALID_PHYSICS_STATE.format(warning_names=", ".join(names))
        if self._warnings_cause_exception:
            raise control.PhysicsError(message)
        _engine.logging.warning(message)  # dm_control's (absl) logger, as its own check

    def _ix(self):
        ix = self.__dict__.get("_index")
        if ix is None:
            ix = self.__dict__["_index"] = _Index(self.model.ptr)
        return ix

    def robot_pose(self) -> np.ndarray:
        """(x, y, yaw) of the chassis on the floor."""
        return np.array(self._pose())

    def _pose(self) -> tuple[float, float, float]:
        ix = self._ix()
        x, y, _, w, qx, qy, z = self.data.ptr.qpos[ix.qpos:ix.qpos + 7].tolist()
        return x, y, math.atan2(2 * (w * z + qx * qy), 1 - 2 * (qy * qy + z * z))

    def ranges(self) -> np.ndarray:
        """Raw rangefinder readings in metres, one per beam; -1 means no hit within cutoff."""
        ix = self._ix()
        return self.data.ptr.sensordata[ix.ranges].copy()

    def goal_vector(self) -> np.ndarray:
        """Goal position relative to the robot, in the robot's frame (x forward, y left)."""
        x, y, yaw = self.robot_pose()
        gx, gy = self._ix().goal
        dx, dy = gx - x, gy - y
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * dx + s * dy, -s * dx + c * dy])

    def goal_distance(self) -> float:
        return float(np.hypot(*self.goal_vector()))

    def in_collision(self) -> bool:
        """True if any robot geom touches an obstacle or wall geom (a MuJoCo contact)."""
        ix = self._ix()
        d = self.data.ptr
        if d.ncon == 0:
            return False
        g = d.contact.geom
        return bool(np.any(ix.pair[g[:, 0], g[:, 1]]))

    def wheel_speeds(self) -> np.ndarray:
        """Measured wheel angular velocities (left, right) in rad/s."""
        return self.data.ptr.qvel[self._ix().wheels].copy()

    def set_robot_pose(self, x: float, y: float, yaw: float) -> None:
        """Place the robot on the floor at (x, y) facing yaw, at rest."""
        ix = self._ix()
        d = self.data.ptr
        a = ix.qpos
        d.qpos[a:a + 7] = [x, y, ix.rest_z, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
        d.qvel[:] = 0.0


class _Index:
    """Addresses into MjModel/MjData arrays, computed once per model."""

    def __init__(self, m: mj.MjModel):
        root = m.joint(PREFIX + "root")
        self.qpos = int(m.jnt_qposadr[root.id])
        chassis = m.body(PREFIX + "chassis").id
        self.rest_z = float(m.body_pos[chassis][2]) if m.body_parentid[chassis] == 0 else 0.04
        self.wheels = np.array([m.jnt_dofadr[m.joint(PREFIX + n).id]
                                for n in ("wheel_left", "wheel_right")])
        rf = [i for i in range(m.nsensor) if m.sensor_type[i] == mj.mjtSensor.mjSENS_RANGEFINDER]
        self.ranges = np.array([m.sensor_adr[i] for i in rf], int)
        if len(self.ranges) and np.all(np.diff(self.ranges) == 1):
            self.ranges = slice(int(self.ranges[0]), int(self.ranges[-1]) + 1)
        self.cutoff = float(m.sensor_cutoff[rf[0]]) if rf else DEFAULT_CUTOFF
        self.n_beams = len(rf)
        self.goal = np.array(m.site_pos[m.site("goal").id][:2], float)
        robot_geom = m.body_rootid[m.geom_bodyid] == chassis
        obstacle = ~robot_geom & (m.geom_type != mj.mjtGeom.mjGEOM_PLANE)
        self.pair = (robot_geom[:, None] & obstacle[None, :]) | (obstacle[:, None] & robot_geom[None, :])


class Measure(NamedTuple):
    """What the task measures at the end of each control step (and at the start)."""

    pose: tuple[float, float, float]  # x, y (m), yaw (rad) of the chassis
    clearance: float  # m from the robot's footprint to the nearest obstacle or wall
    goal_distance: float  # m from the robot's centre to the goal's, straight
    collided: bool  # a contact with an obstacle or wall, or the centre off the floor
    reward_distance: float  # the goal distance the reward reads: straight or geodesic


class Navigation(base.Task):
    """Drive from the start to the goal without touching an obstacle (paper sec. 4.1)."""

    def __init__(self, scenario: Scenario, options: EnvOptions | Mapping | None = None,
                 random=None):
        """options: the environment's options (world.options.EnvOptions, or a mapping of
        some of them; the rest at their defaults); this task reads the reward's, the start
        noise and the goal bonus."""
        super().__init__(random=random)
        self.options = options if isinstance(options, EnvOptions) else EnvOptions.of(options)
        self.scenario = scenario
        # goal_reward "geodesic": progress measured along the shortest path to the goal.
        self._field = None
        if self.options.goal_reward == "geodesic":
            from .planner import DistanceField

            self._field = DistanceField(scenario, arc_step=math.pi / 4)
        self._heading_noise = math.radians(self.options.heading_noise)  # options: degrees
        self._robot = robot_info()
        self._tracker = ClearanceTracker(scenario.box_set(), horizon=self.options.influence
                                         + self._robot.radius, slack=1.0)
        self._xmin, self._ymin, self._xmax, self._ymax = scenario.bounds
        self._gx, self._gy = scenario.goal
        self.outcome = None  # None while running, then "success" or "collision"
        self._state = None

    # -- dm_control Task API ------------------------------------------------------------

    def initialize_episode(self, physics: Physics):
        x, y, yaw = self.scenario.start
        if self.options.start_noise > 0:
            x, y = self._noisy_start(x, y)
        if self._heading_noise > 0:
            yaw += self.random.uniform(-self._heading_noise, self._heading_noise)
        physics.set_robot_pose(x, y, yaw)
        self.outcome = None
        self._reward = 0.0
        self._state = self._measure(physics, x, y, yaw)
        super().initialize_episode(physics)

    START_TRIES = 1000

    def _noisy_start(self, x0: float, y0: float) -> tuple[float, float]:
        """A start position within start_noise of the scenario's: drawn again while it
        would put the robot's disc (plus the planner's margin) into a box or over the
        floor's edge, or the robot into the goal; after START_TRIES draws the exact start
        (always valid: load_scenario checks it)."""
        sc = self.scenario
        need = sc.plan_radius
        boxes = sc.box_set() if sc.boxes else None
        noise = self.options.start_noise
        for _ in range(self.START_TRIES):
            x = x0 + self.random.uniform(-noise, noise)
            y = y0 + self.random.uniform(-noise, noise)
            if not (self._xmin + need <= x <= self._xmax - need
                    and self._ymin + need <= y <= self._ymax - need):
                continue
            if math.hypot(x - self._gx, y - self._gy) <= sc.goal_radius:
                continue
            if boxes is not None and float(np.min(boxes.signed_distance((x, y)))) < need:
                continue
            return x, y
        return x0, y0

    def before_step(self, action, physics: Physics):
        lim = self._robot.max_wheel_speed
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action must be two wheel speeds in rad/s (action_spec(): "
                             f"shape (2,), [-{lim:g}, {lim:g}]), got {action!r}"[:300]) from None
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) (left and right wheel speed, "
                             f"rad/s), got shape {a.shape}")
        left, right = a.tolist()
        tol = lim * (1 + 1e-9)
        if not (-tol <= left <= tol and -tol <= right <= tol):  # also refuses NaN
            raise ValueError(f"action {[left, right]} is outside action_spec(): wheel speeds "
                             f"must be finite and within [-{lim:g}, {lim:g}] rad/s")
        ctrl = physics.data.ptr.ctrl
        ctrl[0] = min(max(left, -lim), lim)
        ctrl[1] = min(max(right, -lim), lim)

    def after_step(self, physics: Physics):
        x, y, yaw = physics._pose()
        before = self._state
        now = self._measure(physics, x, y, yaw)
        step = math.hypot(x - before.pose[0], y - before.pose[1])
        self._reward = rw.paper_reward(before, now, step, self.options)
        if now.collided:
            self.outcome = "collision"
        elif now.goal_distance <= self.scenario.goal_radius:
            self.outcome = "success"
            self._reward += self.options.goal_bonus  # 0 in the paper
        self._state = now

    def _measure(self, physics, x, y, yaw) -> Measure:
        clearance = self._tracker.query(x, y) - self._robot.radius
        goal_dist = math.hypot(self._gx - x, self._gy - y)
        off_floor = not (self._xmin < x < self._xmax and self._ymin < y < self._ymax)
        # Contacts are only possible when the footprint is near a box: every robot geom lies
        # inside its disc, so with 5 cm of clearance no contact can exist (saves the scan).
        collided = off_floor or (clearance < _CONTACT_CHECK_CLEARANCE
                                 and physics.in_collision())
        # The distance the goal reward measures: straight, or along the shortest path.
        reward_dist = goal_dist if self._field is None else self._field.continued(x, y)
        return Measure((x, y, yaw), clearance, goal_dist, collided, reward_dist)

    def get_observation(self, physics: Physics):
        ix = physics._ix()
        r = physics.data.ptr.sensordata[ix.ranges]
        ranges = r * (1.0 / ix.cutoff)  # a new array; readings are clamped to the cutoff
        ranges[r < 0] = 1.0  # no hit within the cutoff
        (x, y, yaw), _, dist, _, _ = self._state
        bearing = math.atan2(self._gy - y, self._gx - x) - yaw
        obs = collections.OrderedDict()
        obs["ranges"] = ranges
        obs["goal"] = np.array([dist, math.sin(bearing), math.cos(bearing)])
        return obs

    def observation_spec(self, physics: Physics):
        n = physics._ix().n_beams
        return collections.OrderedDict(
            ranges=specs.BoundedArray((n,), np.float64, 0.0, 1.0, name="ranges"),
            goal=specs.Array((3,), np.float64, name="goal"),
        )

    def action_spec(self, physics: Physics):
        lim = self._robot.max_wheel_speed
        return specs.BoundedArray((2,), np.float64, np.full(2, -lim), np.full(2, lim),
                                  name="wheel_speeds")

    def get_reward(self, physics: Physics) -> float:
        return self._reward

    def get_termination(self, physics: Physics):
        if self.outcome is not None:
            return 0.0
        return None

    # -- for training loops and renderers -------------------------------------------------

    @property
    def clearance(self) -> float:
        return self._state.clearance

    @property
    def goal_distance(self) -> float:
        return self._state.goal_distance


def load(scenario="paper_fig7", *, seed=None, options: EnvOptions | Mapping | None = None,
         **settings) -> control.Environment:
    """The navigation task as a dm_control `rl.control.Environment` (a `dm_env.Environment`).

    scenario: a shipped scenario name (see `qoselm-mj list`) or a path to an MJCF file, or
    an already loaded `Scenario`.  seed: seeds the task's RandomState (start noise only;
    the default episode start is deterministic).  options / settings: the environment's
    options, an `EnvOptions` (or a mapping), changed by any keyword `settings` of the same
    names; every name, default, unit and range is in `qoselm_mj.world.options.ENV_OPTIONS`
    (angles in degrees): time_limit, control_timestep, n_beams / fov / cutoff (the
    rangefinder fan), influence / dead_band / goal_cone / obstacle_cone (the reward's
    definition, see qoselm_mj.world.reward), start_noise, heading_noise, goal_bonus (a
    reward added on reaching the goal: not in the paper, 0 by default), goal_reward ("cone":
    the paper's table, default; "progress": R_goal in proportion to the change of distance,
    +0.5 per progress_step metres; "geodesic": the same along the shortest path around the
    obstacles).  A bad value is a ValueError naming the option, an unknown name a TypeError.
    """
    _check_scenario_argument(scenario)
    _check_seed(seed)
    opts = _options(options, settings)
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    model = build_model(sc, opts.n_beams, opts.fov, opts.cutoff)
    physics = Physics.from_model(mjcore.MjModel(model))
    task = Navigation(sc, opts, random=seed)
    return control.Environment(physics, task, time_limit=opts.time_limit,
                               control_timestep=opts.control_timestep)


def _check_scenario_argument(scenario) -> None:
    if isinstance(scenario, str) and scenario.lstrip().startswith("<"):
        raise ValueError("scenario: got MJCF text; give a shipped scenario name or the path "
                         "of a scenario file (write the text to a file first)")


def _check_seed(seed) -> None:
    if not (seed is None or isinstance(seed, np.random.RandomState)
            or (isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_))
                and 0 <= seed < 2**32)):
        raise ValueError(f"seed must be None, an integer in 0..2**32-1 or a "
                         f"numpy.random.RandomState, got {seed!r}")


def _options(options, settings: dict) -> EnvOptions:
    """The EnvOptions `load` builds once: `options` (an EnvOptions, a mapping or None)
    with the keyword `settings` applied."""
    if isinstance(options, EnvOptions):
        return options.replace(**settings) if settings else options
    if options is not None and not isinstance(options, Mapping):
        raise TypeError(f"options must be an EnvOptions or a mapping, got {options!r}"[:300])
    return EnvOptions.of(options, **settings)
