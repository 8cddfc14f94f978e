"""The environments as the learners see them: what a learner needs to know of one (its spec),
whether a saved learner fits another, and the adapters the episode loop steps.

* `env_spec(env)`: the kind and spaces of an environment -- the robot task (its dm_env from
  `qoselm_mj.load`, its rangefinder fan read from the model, or its Gymnasium face
  `qoselm_mj.gym.QoselmEnv`) or a Gymnasium env with a ``Box`` observation and ``Discrete``
  actions (an `EnvSpec`); anything else is a one-line `LearnerError`.  `same_spec` says whether a learner
  of one spec fits an environment of another, `describe` names a spec in such a message,
  `saved_spec` reads one back from a saved learner.
* `RobotDmEnv`, `GymEnv`: one environment as `learners.play_episode` steps it
  (reset() -> obs; step(action) -> obs, reward, terminal, last; outcome()).
* `DiscreteActions`: a Gymnasium ``Discrete`` space as the agents' action set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import QoselmError


class LearnerError(QoselmError, ValueError):
    """A learner cannot be built, saved or loaded as asked (one-line message)."""


# ------------------------------------------------------------------------------ actions

class DiscreteActions:
    """A Gymnasium Discrete(n, start) space as an action set: index i -> start + i."""

    def __init__(self, n: int, start: int = 0):
        self.n, self.start = int(n), int(start)
        self.name = f"discrete{self.n}"
        self.names = tuple(str(self.start + i) for i in range(self.n))

    def __len__(self):
        return self.n

    def command(self, index: int) -> int:
        return self.start + int(index)


# ------------------------------------------------------------------------------ environments

def _robot_fan(physics) -> tuple[int, float, float]:
    """(n_beams, fov, cutoff) of the task's rangefinder fan, read from its model."""
    import mujoco

    from ..world.robot import beam_angles

    m = physics.model.ptr if hasattr(physics.model, "ptr") else physics.model
    rf = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_RANGEFINDER]
    if not rf:
        raise LearnerError("the dm_env environment has no rangefinders: not the qoselm-mj task")
    angles = []
    for i in rf:
        z = np.zeros(3)
        mujoco.mju_rotVecQuat(z, np.array([0.0, 0.0, 1.0]), m.site_quat[m.sensor_objid[i]])
        angles.append(math.atan2(z[1], z[0]))
    angles = np.array(angles)
    n = len(rf)
    cutoff = float(m.sensor_cutoff[rf[0]])
    spread = math.degrees(float(angles.max() - angles.min())) if n > 1 else 90.0
    for fov in (360.0, round(spread, 6)):  # the two ways robot.beam_angles lays out a fan
        ref = beam_angles(n, fov)
        if np.allclose(np.angle(np.exp(1j * (ref - angles))), 0.0, atol=1e-6):
            return n, fov, cutoff
    raise LearnerError("the task's rangefinder fan is not one robot.beam_angles lays out")


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """What a learner knows of its environment (and saves, as `to_tree()`): the robot task
    (its face, rangefinder fan and, on the Gymnasium face, its action set) or a generic
    env's Box observation and Discrete actions."""
    kind: str  # "robot" or "box"
    face: str | None = None  # robot: "dm_env" (qoselm_mj.load) or "gym" (its Gymnasium face)
    n_beams: int | None = None
    fov: float | None = None  # degrees
    cutoff: float | None = None  # m
    actions: str | None = None  # robot: the Gymnasium face's action set (None: any)
    shape: list | None = None  # box: the observation's shape
    low: np.ndarray | None = None
    high: np.ndarray | None = None
    n_actions: int | None = None  # box: the Discrete space
    start: int | None = None

    @classmethod
    def robot(cls, face: str, n_beams, fov, cutoff, actions=None) -> "EnvSpec":
        return cls("robot", face=face, n_beams=n_beams, fov=fov, cutoff=cutoff,
                   actions=actions)

    @classmethod
    def box(cls, shape, low, high, n_actions: int, start: int) -> "EnvSpec":
        return cls("box", shape=shape, low=low, high=high, n_actions=n_actions, start=start)

    @property
    def is_box(self) -> bool:
        return self.kind == "box"

    @property
    def is_robot(self) -> bool:
        return self.kind == "robot"

    @property
    def robot_dm_env(self) -> bool:
        """The robot task's dm_env (dict observations, wheel-speed actions)."""
        return self.kind == "robot" and self.face == "dm_env"

    def to_tree(self) -> dict:
        """The saved form (a saved learner's "env" table; saved_spec reads it back)."""
        if self.is_box:
            return {"kind": "box", "shape": self.shape, "low": self.low, "high": self.high,
                    "n_actions": self.n_actions, "start": self.start}
        return {"kind": self.kind, "face": self.face, "n_beams": self.n_beams, "fov": self.fov,
                "cutoff": self.cutoff, "actions": self.actions}


def env_spec(env) -> EnvSpec:
    """What a learner needs to know of an environment (and saves): its kind and spaces."""
    if env is None:
        raise LearnerError("no environment given")
    if hasattr(env, "num_envs"):
        raise LearnerError("a vectorised environment: pass one Gymnasium environment")
    if hasattr(env, "observation_spec") and hasattr(env, "physics") and \
            not hasattr(env, "observation_space"):
        from ..world.task import Navigation

        if not isinstance(getattr(env, "task", None), Navigation):
            raise LearnerError("a dm_env environment must be the qoselm-mj task "
                               "(qoselm_mj.load); wrap other tasks as a Gymnasium env with "
                               "a Box observation and Discrete actions")
        n, fov, cutoff = _robot_fan(env.physics)
        return EnvSpec.robot("dm_env", n, fov, cutoff)
    try:
        from gymnasium import spaces
    except ImportError:  # pragma: no cover - only without gymnasium
        raise LearnerError("a Gymnasium environment needs gymnasium installed") from None
    inner = getattr(env, "unwrapped", env)
    obs, act = getattr(env, "observation_space", None), getattr(env, "action_space", None)
    if not isinstance(act, spaces.Discrete):
        raise LearnerError(f"the learners need Discrete actions, the environment has "
                           f"{act!r}")
    if type(inner).__name__ == "QoselmEnv" and type(inner).__module__ == "qoselm_mj.world.gym":
        o = inner.env_options
        return EnvSpec.robot("gym", int(o["n_beams"]), float(o["fov"]), float(o["cutoff"]),
                             inner.actions.name)
    if not isinstance(obs, spaces.Box):
        raise LearnerError(f"the learners need a Box observation, the environment has "
                           f"{obs!r}")
    return EnvSpec.box([int(s) for s in obs.shape],
                       np.asarray(obs.low, np.float64).reshape(-1).copy(),
                       np.asarray(obs.high, np.float64).reshape(-1).copy(),
                       int(act.n), int(act.start))


def describe(spec: EnvSpec) -> str:
    if spec.is_box:
        return f"Box observations of shape {tuple(spec.shape)} and {spec.n_actions} actions"
    return (f"the robot task ({spec.face}) with {spec.n_beams} beams over "
            f"{spec.fov:g} degrees, cutoff {spec.cutoff:g} m")


def same_spec(a: EnvSpec, b: EnvSpec, any_face: bool = False) -> bool:
    """Whether a learner for spec a fits an environment of spec b (any_face: the robot's
    dm_env and Gymnasium faces count as one: the same inputs, other action encodings)."""
    if a.kind != b.kind:
        return False
    if a.is_robot:
        from ..world.robot import beam_angles

        same_fan = a.n_beams == b.n_beams and np.allclose(
            beam_angles(a.n_beams, a.fov), beam_angles(b.n_beams, b.fov), atol=1e-6)
        return ((any_face or a.face == b.face) and same_fan and a.cutoff == b.cutoff
                and (a.actions is None or b.actions is None or a.actions == b.actions))
    return (a.shape == b.shape and a.n_actions == b.n_actions and a.start == b.start
            and np.array_equal(a.low, b.low) and np.array_equal(a.high, b.high))


class RobotDmEnv:
    """The qoselm-mj dm_control task as the episode loop sees it."""

    def __init__(self, env):
        self.env = env
        self.physics = env.physics

    def reset(self):
        return self.env.reset().observation

    def step(self, command):
        ts = self.env.step(command)
        last = ts.last()
        checked_reward(ts.reward)  # a NaN reward would poison the learner silently
        return ts.observation, ts.reward, last and ts.discount == 0.0, last

    def outcome(self, terminal: bool, last: bool):
        return self.env.task.outcome or "timeout"


MAX_REWARD = 1e12  # |reward|: beyond it gamma * Q sums overflow to inf and then NaN


def checked_reward(reward) -> float:
    """An environment's reward as a float; LearnerError for NaN, inf, a huge or complex
    one (each would leave the learner's Q values NaN without a word)."""
    if type(reward) is float and abs(reward) <= MAX_REWARD:  # the usual case, fast
        return reward
    if isinstance(reward, (bool, np.bool_)) or np.iscomplexobj(reward):
        raise LearnerError(f"the environment returned a reward of {reward!r}; expected a "
                           f"real number")
    try:
        r = float(reward)
    except (TypeError, ValueError):
        raise LearnerError(f"the environment returned a reward of {reward!r}; expected a "
                           f"number") from None
    if not (abs(r) <= MAX_REWARD):
        raise LearnerError(f"the environment returned a reward of {r!r}; rewards must be "
                           f"finite and within +-{MAX_REWARD:g}")
    return r


class GymEnv:
    """A Gymnasium environment as the episode loop sees it; the first reset is seeded."""

    def __init__(self, env, seed: int | None):
        self.env = env
        self._seed = seed
        self.info = {}

    @property
    def physics(self):  # the robot's Gymnasium face (recorders of MuJoCo states)
        return self.env.unwrapped.physics

    def reset(self):
        if self._seed is not None:
            obs, self.info = self.env.reset(seed=self._seed)
            self._seed = None
        else:
            obs, self.info = self.env.reset()
        return obs

    def step(self, action):
        obs, reward, terminated, truncated, self.info = self.env.step(action)
        checked_reward(reward)  # (passed on as it is: a float32 reward stays one)
        return obs, reward, bool(terminated), bool(terminated or truncated)

    def outcome(self, terminal: bool, last: bool):
        out = self.info.get("outcome") if isinstance(self.info, dict) else None
        if out is not None:
            return out
        return "terminated" if terminal else "truncated" if last else "cut"


def saved_spec(s: dict) -> EnvSpec:
    """A saved learner's "env" table (EnvSpec.to_tree's form) as its EnvSpec."""
    if s["kind"] == "box":
        return EnvSpec.box([int(v) for v in s["shape"]], np.asarray(s["low"], np.float64),
                           np.asarray(s["high"], np.float64), int(s["n_actions"]),
                           int(s["start"]))
    if s["kind"] == "robot":
        return EnvSpec.robot(str(s["face"]), int(s["n_beams"]), float(s["fov"]),
                             float(s["cutoff"]), s["actions"])
    raise ValueError(f"unknown environment kind {s['kind']!r}")


__all__ = ["DiscreteActions", "EnvSpec", "GymEnv", "LearnerError", "RobotDmEnv", "describe",
           "env_spec", "same_spec", "saved_spec"]
