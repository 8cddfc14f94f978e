"""Tabular Q / TD learning: the paper's baseline "TD algorithm" (Table 1), eq. 1.

The observation is discretised by features.Discretizer (goal-bearing sector x obstacle
bins ahead / left / right); Q is a table initialised at random (sec. 2.1, Step 1) and
moved by eq. 1 with kappa = 0.7, gamma = 0.95.
"""

from __future__ import annotations

import numpy as np

from .base import Agent, eq1_target, next_q, td_error
from .features import discretizer as make_discretizer


class TDAgent(Agent):
    algo = "td"

    def __init__(self, cfg: dict, beam_angles, cutoff: float, seed: int, discretizer=None,
                 actions=None):
        super().__init__(cfg, seed, actions)
        # discretizer: another observation -> state index map (with n_states), e.g. the
        # learners' BoxDiscretizer for a generic environment; default the robot's.
        self.disc = discretizer if discretizer is not None else make_discretizer(
            cfg, beam_angles, cutoff)
        self.q = self.rng.uniform(0.0, cfg["q_init"], (self.disc.n_states, self.n_actions))
        # The episode loop asks for the state of each observation up to four times (act,
        # the recorder's Q values, learn as next_obs and as obs): the last two are kept.
        self._seen = [(None, 0), (None, 0)]

    def _state(self, obs) -> int:
        seen = self._seen
        for o, s in seen:
            if o is obs:
                return s
        s = self.disc(obs)
        seen[0] = seen[1]
        seen[1] = (obs, s)
        return s

    def q_values(self, obs) -> np.ndarray:
        return self.q[self._state(obs)]

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        s, s2 = self._state(obs), self._state(next_obs)
        q_next = next_q(self.q[s2], next_action, self.sarsa)
        q_sa = self.q[s, action]
        self.record_td_error(td_error(q_sa, reward, q_next, self.gamma, terminal))
        self.q[s, action] = eq1_target(q_sa, reward, q_next, self.kappa, self.gamma, terminal)
        self.steps += 1

    def _learned_state(self) -> dict:
        return {"q": self.q.copy()}

    def _set_learned_state(self, state: dict) -> None:
        self.q = state["q"].astype(np.float64, copy=True)
