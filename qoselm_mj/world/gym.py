"""A Gymnasium face of the navigation task, with the discrete action set the agents use.

    import gymnasium
    env = gymnasium.make("qoselm_mj.gym:QoselmMJ-v0", scenario="paper_fig7", time_limit=30.0)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(0)      # 0 = forward (arc3)

``"qoselm_mj.gym:QoselmMJ-v0"`` makes Gymnasium import this module, which registers the
id (so does ``import qoselm_mj.gym``; with Gymnasium 0.26-0.29 the package's
``gymnasium.envs`` entry point registers it on ``import gymnasium``, see
`qoselm_mj.world.registration`).  The spec's ``max_episode_steps`` is 240, the default time
limit (60 s) in control steps (0.25 s); the task ends an episode at its own time limit
as well (truncated), so a shorter ``time_limit`` needs nothing more, and a longer one
needs ``max_episode_steps`` passed to ``gymnasium.make`` too (the environment cannot see
the TimeLimit wrapper's value: make leaves it out of the spec it gives the env).

It is the same dm_control task underneath (`qoselm_mj.world.task.load`): same physics, reward,
observation content and episode protocol.  Only the interface changes:

* Action: ``Discrete(n)``, an index into `qoselm_mj.world.actions.ActionSet` (default
  "arc3": 0 forward, 1 arc left, 2 arc right), turned into the two wheel speeds by
  ``ActionSet.command``, exactly as the Q-OSELM / PSO-ELM / TD agents drive.
* Observation: one flat float32 vector of length ``n_beams + 3``::

      obs[0:n_beams]      ranges: beam i's distance / cutoff, 1 = no hit (the dm_control
                          observation "ranges", beam order as there: robot.beam_angles)
      obs[n_beams]        goal distance in m (from the robot centre to the goal centre)
      obs[n_beams + 1]    sin of the goal bearing in the robot frame (left positive)
      obs[n_beams + 2]    cos of the goal bearing

  i.e. ``concatenate([ts.observation["ranges"], ts.observation["goal"]])`` cast to float32
  (`flatten_observation`).  Bounds: ranges in [0, 1], distance in [0, floor diagonal
  + 1 m] (`max_goal_distance`), sin/cos in [-1, 1].
* Episode end: a collision or entering the goal disc ends the dm_env episode with
  discount 0, which is ``terminated=True``; the time limit ends it with discount 1, which
  is ``truncated=True`` (a learner should bootstrap there).  Stepping after either without
  a reset is an error.
* info: ``outcome`` (None while running, then "success", "collision" or, on the time
  limit, "timeout" as in training), ``is_success`` (bool), ``pose`` ((x, y, yaw) of the
  chassis, float64), ``path_length`` (metres driven since the reset: the sum of the planar
  distances between successive control-step poses, the same measure as
  `qoselm_mj.training.rollout.Rollout.path_length`), ``discount`` (the dm_env discount),
  ``steps``.

Environment options are the keys of the ``[env]`` section of a run configuration
(`qoselm_mj.world.options.ENV_OPTIONS`: time_limit, control_timestep, n_beams, fov, cutoff,
influence, dead_band, goal_cone, obstacle_cone, start_noise, heading_noise, ...), with
their defaults, units (angles in degrees) and ranges as there, checked once into an
`EnvOptions` (``env.options``; ``env.env_options`` is the same as a dict); an unknown key
is a TypeError.  ``reset(seed=s)`` reseeds the task's RandomState, which only the
start noise draws from; the default start is deterministic.

The shimmy converter (`shimmy.dm_control_compatibility.DmControlCompatibilityV0`) was not
used: it exposes the dm_env specs as they are (a Dict observation and a continuous Box of
wheel speeds), its ``reset(seed=...)`` does not reseed the task, and it reports neither
outcome nor path length.  The discount -> terminated/truncated rule here is the same as
its (shimmy.utils.dm_env.dm_env_step2gym_step).
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
from gymnasium import spaces

from .options import EnvOptions
from .actions import ActionSet
from .registration import ENV_ID, register

__all__ = ["ENV_ID", "QoselmEnv", "flatten_observation", "make_env", "register"]


def flatten_observation(observation) -> np.ndarray:
    """The dm_control observation dict -> the flat float32 Gymnasium observation."""
    r = observation["ranges"]
    out = np.empty(len(r) + 3, np.float32)
    out[:len(r)] = r
    out[len(r):] = observation["goal"]
    return out


class QoselmEnv(gymnasium.Env):
    """The navigation task as a `gymnasium.Env` (see the module docstring).

    scenario: a shipped scenario name, an MJCF path or a loaded `Scenario`.  actions: the
    discrete action set's name (world.actions.ACTION_SETS).  render_mode: None or
    "rgb_array" (an off-screen frame from the scenario's top-down camera, `render_size`
    = (width, height)).  Every other keyword is an env option (config [env] keys).
    """

    METADATA = {"render_modes": ["rgb_array"], "render_fps": 10}

    # An instance property (as wrappers have), not a class dict: gymnasium.make then hands
    # render_mode="human" to __init__, which refuses it in one line, instead of wrapping
    # the env in HumanRendering, which fails with pygame's import error when it is called.
    @property
    def metadata(self):
        return self.__dict__.get("_metadata", self.METADATA)

    @metadata.setter
    def metadata(self, value):
        self._metadata = value

    def __init__(self, scenario="paper_fig7", actions: str = "arc3",
                 render_mode: str | None = None, render_size=(640, 480), **env_options):
        from .scenario import Scenario, load_scenario
        from .task import load

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}"
                             + (" (this env renders off-screen; show its rgb_array frames "
                                "with gymnasium.wrappers.HumanRendering, which needs pygame)"
                                if render_mode == "human" else ""))
        try:
            w, h = (int(v) for v in render_size)
        except (TypeError, ValueError):
            raise ValueError(f"render_size must be (width, height), got {render_size!r}") \
                from None
        if not (1 <= w <= 8192 and 1 <= h <= 8192) or any(
                isinstance(v, (bool, float)) and not float(v).is_integer() for v in render_size):
            raise ValueError(f"render_size must be two whole numbers of pixels in 1..8192, "
                             f"got {render_size!r}")
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.options = EnvOptions.of(env_options)  # TypeError for an unknown name
        self.env_options = self.options.as_dict()
        self._env = load(self.scenario, options=self.options)
        self.actions = ActionSet(actions)
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.metadata = {**self.metadata, "render_fps": 1.0 / self._env.control_timestep()}

        n = self._env.physics._ix().n_beams
        low = np.concatenate([np.zeros(n), [0.0, -1.0, -1.0]]).astype(np.float32)
        # The goal lies on the floor and the robot's centre leaves the floor only on an
        # episode's last step (a collision), by at most one control step's travel: the floor's
        # diagonal plus 1 m bounds the goal distance.
        xmin, ymin, xmax, ymax = self.scenario.bounds
        self.max_goal_distance = math.hypot(xmax - xmin, ymax - ymin) + 1.0
        high = np.concatenate([np.ones(n), [self.max_goal_distance, 1.0, 1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Discrete(len(self.actions))
        self.n_beams = n
        self._pose = None
        self._path = 0.0
        self._steps = 0
        self._done = True

    # -- the dm_control side --------------------------------------------------------------

    @property
    def dm_env(self):
        """The underlying dm_control `rl.control.Environment`."""
        return self._env

    @property
    def task(self):
        return self._env.task

    @property
    def physics(self):
        return self._env.physics

    # -- Gymnasium API --------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.task.random.seed(seed)
        ts = self._env.reset()
        self._pose = self._env.physics._pose()
        self._path = 0.0
        self._steps = 0
        self._done = False
        return flatten_observation(ts.observation), self._info(None, None)

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if isinstance(action, np.ndarray) and action.ndim == 0:
            action = action[()]
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise ValueError(f"action {action!r}: expected an integer index of "
                             f"Discrete({self.action_space.n})")
        a = int(action)
        if not 0 <= a < self.action_space.n:
            raise ValueError(f"action {action!r} outside Discrete({self.action_space.n})")
        ts = self._env.step(self.actions.command(a))
        x, y, yaw = pose = self._env.physics._pose()
        self._path += math.hypot(x - self._pose[0], y - self._pose[1])
        self._pose = pose
        self._steps += 1
        terminated = truncated = False
        outcome = self._env.task.outcome
        if ts.last():
            self._done = True
            if ts.discount == 0.0:
                terminated = True
            else:
                truncated = True
                outcome = outcome or "timeout"
        return (flatten_observation(ts.observation), float(ts.reward), terminated, truncated,
                self._info(outcome, float(ts.discount)))

    def _info(self, outcome, discount):
        return {
            "outcome": outcome,
            "is_success": outcome == "success",
            "pose": np.array(self._pose),
            "path_length": self._path,
            "discount": discount,
            "steps": self._steps,
        }

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        w, h = self.render_size
        return self._env.physics.render(height=h, width=w, camera_id="top")


def make_env(scenario="paper_fig7", **kwargs) -> QoselmEnv:
    """`QoselmEnv(scenario, **kwargs)` without gymnasium.make's wrappers."""
    return QoselmEnv(scenario, **kwargs)


register()  # registration.register: ENV_ID with max_episode_steps for the default limit
