"""A hand-written control for the learners: pure pursuit of the planner's shortest path with
the learners' own discrete actions.

It knows the map and its pose (the learners know neither), so it is not a competitor but a
yardstick: what the discrete actions can achieve (its path error), and what the reward pays
for a near-shortest path (its discounted return), against which a learned greedy path's
return says whether the reward or the learner keeps that path long.

    from qoselm_mj.learn.controllers import pursuit_episode
    ep = pursuit_episode(env, actions)   # steps, outcome, path length, rewards
"""

from __future__ import annotations

import math

import numpy as np


class PurePursuit:
    """Each decision: the point `lookahead` metres along the path beyond the robot's nearest
    path point is the aim; the action whose heading change (omega x control step) best
    cancels the heading error is taken."""

    def __init__(self, waypoints, body_actions, control_timestep: float, lookahead: float = 0.2):
        self.path = np.asarray(waypoints, float)
        seg = np.diff(self.path, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.turns = np.asarray(body_actions, float)[:, 1] * control_timestep
        self.lookahead = float(lookahead)

    def _station(self, p) -> float:
        """Arc length of the path point nearest to p."""
        a, b = self.path[:-1], self.path[1:]
        d = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(self.seg_len ** 2, 1e-12), 0, 1)
        q = a + t[:, None] * d
        k = int(np.argmin(np.hypot(*(q - p).T)))
        return float(self.cum[k] + t[k] * self.seg_len[k])

    def _point_at(self, s: float):
        s = min(max(s, 0.0), float(self.cum[-1]))
        k = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.seg_len) - 1)
        t = (s - self.cum[k]) / max(self.seg_len[k], 1e-12)
        return self.path[k] + t * (self.path[k + 1] - self.path[k])

    def act(self, x: float, y: float, yaw: float) -> int:
        p = np.array([x, y])
        aim = self._point_at(self._station(p) + self.lookahead)
        err = math.atan2(aim[1] - y, aim[0] - x) - yaw
        err = math.atan2(math.sin(err), math.cos(err))
        return int(np.argmin(np.abs(err - self.turns)))


def pursuit_episode(env, actions, lookahead: float = 0.2, gamma: float = 0.95) -> dict:
    """One episode of PurePursuit along the scenario's shortest path in a dm_control env.

    Returns steps, outcome, path length, path error, the rewards and their discounted sum
    from the start (gamma)."""
    sc = env.task.scenario
    ctl = PurePursuit(sc.shortest.waypoints, actions.body, env.control_timestep(), lookahead)
    ts = env.reset()
    physics = env.physics
    poses = [physics.robot_pose()]
    rewards = []
    while not ts.last():
        a = ctl.act(*poses[-1])
        ts = env.step(actions.command(a))
        rewards.append(float(ts.reward))
        poses.append(physics.robot_pose())
    p = np.asarray(poses)[:, :2]
    length = float(np.hypot(*np.diff(p, axis=0).T).sum())
    outcome = env.task.outcome or "timeout"
    return {"steps": len(rewards), "outcome": outcome, "path_length": length,
            "path_error": length / sc.shortest.length - 1.0 if outcome == "success" else None,
            "rewards": rewards, "discounted_return": discounted_return(rewards, gamma)}


def discounted_return(rewards, gamma: float) -> float:
    """sum_t gamma^t r_t from the first step."""
    g = 0.0
    for r in reversed(list(rewards)):
        g = r + gamma * g
    return float(g)
