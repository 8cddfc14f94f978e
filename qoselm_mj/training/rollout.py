"""The record of one episode (`Rollout`), and `run_episode`, which plays and records one.

A Rollout is what a run directory keeps of an episode (RUN/episodes/NNNNNN.npz holds the
`arrays()` of its training and greedy rollouts, prefixed "train_" and "greedy_"), what
`render` replays and what `trace` compares step by step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..learn.envs import RobotDmEnv
from ..learn.learners import play_episode

ARRAYS = ("pose", "qpos", "qvel", "action", "q", "reward")  # an episode file's, per kind


@dataclass
class Rollout:
    """One episode: per control step poses, MuJoCo states, actions, rewards, and the
    agent's Q values of all actions at each decision (what chose the action; for TD the
    table row), so two runs can be compared step by step (qoselm_mj.training.trace).

    While an episode is recorded the per-step fields are lists; a record read back from
    arrays (`from_arrays`) holds numpy arrays: pose (T+1, 3), qpos (T+1, nq), qvel
    (T+1, nv), action (T,), q (T+1, n_actions; empty in files from before Q values were
    kept), reward (T,).
    """

    pose: list = field(default_factory=list)
    qpos: list = field(default_factory=list)
    qvel: list = field(default_factory=list)
    action: list = field(default_factory=list)
    q: list = field(default_factory=list)
    reward: list = field(default_factory=list)
    outcome: str = "timeout"
    number: int | None = None  # the training episode (None: rolled out now, not stored)
    kind: str = "train"  # "train" (exploring, learning) or "greedy" (evaluation)

    def record_state(self, physics):
        d = physics.data.ptr
        self.pose.append(physics._pose())
        self.qpos.append(d.qpos.copy())
        self.qvel.append(d.qvel.copy())

    # -- the recorder of learners.play_episode -----------------------------------------------

    def begin(self, env):
        self.record_state(env.physics)

    def step(self, env, action, reward):
        self.action.append(action)
        self.reward.append(float(reward))
        self.record_state(env.physics)

    def record_q(self, values):
        self.q.append(np.array(values, np.float64))

    def end(self, outcome):
        self.outcome = outcome

    # -- what it says -------------------------------------------------------------------------

    @property
    def steps(self) -> int:
        return len(self.reward)

    @property
    def total_reward(self) -> float:
        return float(sum(self.reward))

    def path_length(self) -> float:
        p = np.asarray(self.pose)[:, :2]
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    @property
    def title(self) -> str:
        if self.number is None:
            return f"{self.kind} rollout of the saved agent"
        return f"episode {self.number} {self.kind}"

    # -- as arrays ----------------------------------------------------------------------------

    def arrays(self) -> dict:
        return {
            "pose": np.asarray(self.pose, np.float64),
            "qpos": np.asarray(self.qpos, np.float64),
            "qvel": np.asarray(self.qvel, np.float64),
            "action": np.asarray(self.action, np.int16),
            "q": np.asarray(self.q, np.float64),
            "reward": np.asarray(self.reward, np.float64),
            "outcome": np.array(self.outcome),
        }

    @classmethod
    def from_arrays(cls, arrays: dict, prefix: str = "", **meta) -> Rollout:
        """The record held by `arrays` under names `prefix` + those of arrays() (an
        episode file: prefix "train_" or "greedy_"); meta: number, kind."""
        a = {k: np.asarray(arrays[prefix + k]) if prefix + k in arrays else np.zeros(0)
             for k in ARRAYS}
        return cls(**a, outcome=str(arrays[prefix + "outcome"]), **meta)


def run_episode(env, agent, learn: bool, greedy: bool) -> Rollout:
    """One episode of the task's dm_env from the start, recorded (learners.play_episode).
    learn: update the agent from each transition."""
    return play_episode(RobotDmEnv(env), agent, learn=learn, greedy=greedy,
                        recorder=Rollout()).record


def episode_metrics(ro: Rollout, shortest: float, prefix: str = "") -> dict:
    length = ro.path_length()
    success = ro.outcome == "success"
    out = {
        f"{prefix}steps": ro.steps,
        f"{prefix}return": ro.total_reward,
        f"{prefix}success": success,
        f"{prefix}collision": ro.outcome == "collision",
        f"{prefix}path_length": length,
        f"{prefix}path_error": (length / shortest - 1.0) if success and shortest > 0 else None,
    }
    if not prefix:
        out["timeout"] = ro.outcome == "timeout"
    return out
