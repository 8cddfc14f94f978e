"""Q-OSELM-Ensemble (beyond the paper): an ensemble of Q-OSELMs on different random hidden
layers (issue 17, item 2: "an ensemble of OS-ELMs on different random layers").

Each of the ``n_members`` members is a complete Q-OSELM (`QOSELMAgent`: its own random
hidden layer of eq. 4 drawn from its own seed, its own OS-ELM outputs updated by eq. 16
and 20 after every control step, its own frozen target network for eq. 1, its own
end-of-episode refit, eq. 7, on the stored transitions).  All members learn from every
transition.  The ensemble's Q is the members' mean (`ensemble_q`), which the greedy
evaluation follows.

Exploration (``ensemble_explore``):

* ``"epsilon"``: epsilon-greedy on the mean Q, as Q-OSELM;
* ``"member"`` (default): each training episode follows one member, drawn at random at the
  episode's start, greedily (epsilon-greedy with the schedule of Q-OSELM): the members
  disagree where the data say little, so following one of them commits a whole episode to
  one plausible reading of the unexplored parts (the deep exploration of bootstrapped DQN,
  Osband et al. 2016, here with random layers instead of bootstrap masks).

Members bootstrap eq. 1 from their own target networks, so they stay different where the
data do not tie them down.
"""

from __future__ import annotations

import numpy as np

from .base import Agent, greedy_index
from .q_oselm import QOSELMAgent


def ensemble_q(member_q) -> np.ndarray:
    """The ensemble's Q(s, .): the mean of the members' Q(s, .) (rows: members)."""
    return np.mean(member_q, axis=0)


def member_seeds(seed: int, n: int) -> list[int]:
    """The members' seeds: independent streams of numpy's SeedSequence spawned from `seed`."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(int(seed)).spawn(n)]


class QOSELMEnsembleAgent(Agent):
    algo = "q-oselm-ensemble"

    def __init__(self, cfg, beam_angles, cutoff, seed, features=None, actions=None):
        super().__init__(cfg, seed, actions)
        n = int(cfg["n_members"])  # n_members >= 1 and init 'ridge': learn.options
        self.members = [QOSELMAgent(cfg, beam_angles, cutoff, s, features, actions)
                        for s in member_seeds(seed, n)]
        self.features = self.members[0].features
        self.leader = -1  # the member the current training episode follows (-1: none yet)

    def _take_scalars(self, cfg: dict) -> None:
        super()._take_scalars(cfg)
        self.explore = cfg["ensemble_explore"]  # 'member' or 'epsilon' (learn.options)

    @property
    def fit_r2(self):
        r = [m.fit_r2 for m in self.members if m.fit_r2 is not None]
        return float(np.mean(r)) if r else None

    def q_values(self, obs) -> np.ndarray:
        return ensemble_q([m.q_values(obs) for m in self.members])

    def greedy_q_values(self, obs) -> np.ndarray:
        """The greedy policy's Q(s, .): the mean of the members' (greedy_average: each
        member's averaged weights)."""
        return ensemble_q([m.greedy_q_values(obs) for m in self.members])

    def act(self, obs, greedy: bool = False) -> int:
        if greedy:
            return greedy_index(self.greedy_q_values(obs))
        if self.explore == "member":
            if self.leader < 0:
                self.leader = int(self.rng.integers(len(self.members)))
            if self.rng.random() < self.epsilon:
                return int(self.rng.integers(self.n_actions))
            return greedy_index(self.members[self.leader].q_values(obs))
        return super().act(obs, greedy)

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        for m in self.members:
            m.learn(obs, action, reward, next_obs, terminal, next_action)
            self.record_td_error_from(m)
        self.steps += 1

    def record_td_error_from(self, m) -> None:
        """Move a member's TD-error sums into the ensemble's (one mean over all members)."""
        self._td_abs += m._td_abs
        self._td_n += m._td_n
        m._td_abs, m._td_n = 0.0, 0

    def set_outcome(self, outcome: str | None) -> None:
        for m in self.members:
            m.set_outcome(outcome)

    def end_episode(self) -> dict:
        for m in self.members:
            m.end_episode()
        self.leader = -1
        return {**super().end_episode(), "fit_r2": self.fit_r2}

    # -- state --------------------------------------------------------------------------

    def _learned_state(self) -> dict:
        return {"leader": int(self.leader),
                "members": {str(i): {"episode": int(m.episode), "steps": int(m.steps),
                                     **m._learned_state()}
                            for i, m in enumerate(self.members)}}

    def set_state(self, state: dict) -> None:
        members = state.get("members") if isinstance(state, dict) else None
        if isinstance(members, dict):
            names = {str(i): m for i, m in enumerate(self.members)}
            state = {**state, "members": {k: names[k].greedy_state(v) if k in names else v
                                          for k, v in members.items()}}
        super().set_state(state)

    def _state_template(self) -> dict:
        template = super()._state_template()
        for i, m in enumerate(self.members):
            for k in m.VARIABLE:
                template["members"][str(i)][k] = None
        return template

    def _set_learned_state(self, state: dict) -> None:
        from .base import check_state

        members = state["members"]
        if not isinstance(members, dict) or sorted(members) != sorted(
                str(i) for i in range(len(self.members))):
            raise ValueError(f"agent.members: expected {len(self.members)} members")
        leader = state["leader"]
        if isinstance(leader, bool) or not isinstance(leader, (int, np.integer)) \
                or not -1 <= leader < len(self.members):
            raise ValueError(f"agent.leader: {leader!r} is not a member")
        for i, m in enumerate(self.members):
            s = m.greedy_state(members[str(i)])
            template = {"episode": 0, "steps": 0, **m._learned_state()}
            for k in m.VARIABLE:
                template[k] = None
            check_state(template, s, f"agent.members.{i}")
            for k in ("episode", "steps"):
                if isinstance(s[k], bool) or not 0 <= int(s[k]) < 2**62:
                    raise ValueError(f"agent.members.{i}.{k}: {s[k]!r} is not a count")
            m.episode, m.steps = int(s["episode"]), int(s["steps"])
            m._set_learned_state({k: v for k, v in s.items() if k not in ("episode", "steps")})
        self.leader = int(leader)

    def apply_config(self, cfg: dict) -> None:
        super().apply_config(cfg)
        for m in self.members:
            m.apply_config(cfg)


__all__ = ["QOSELMEnsembleAgent", "ensemble_q", "member_seeds"]
