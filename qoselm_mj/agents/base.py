"""The agent protocol shared by all learners, and the paper's eq. 1.

An agent picks discrete actions (indices into its ActionSet) from observations and
learns from transitions:

    a = agent.act(obs)                  # epsilon-greedy while training
    a = agent.act(obs, greedy=True)     # greedy evaluation (no randomness used)
    agent.learn(obs, a, r, next_obs, terminal, next_action)
    stats = agent.end_episode()         # once per training episode
    state = agent.get_state(); agent.set_state(state)   # exact checkpoints
"""

from __future__ import annotations

import copy

import numpy as np

from .actions import ActionSet


def eq1_target(q_sa, reward, q_next, kappa: float, gamma: float, terminal):
    """Eq. 1: Q(s,a) + kappa [R(s,a) + gamma Q(s', a') - Q(s,a)].

    On a terminal transition (collision or goal) there is no future: Q(s', a') = 0.
    A time-limit cut is not terminal and bootstraps from s'.  Works on scalars and on
    numpy arrays of transitions alike.
    """
    if np.ndim(terminal) == 0:
        future = 0.0 if terminal else gamma * q_next
    else:
        future = np.where(terminal, 0.0, gamma * np.asarray(q_next))
    return q_sa + kappa * (reward + future - q_sa)


def linear_epsilon(episode: int, start: float, end: float, decay_episodes: int) -> float:
    """Exploration rate for a training episode: linear from start to end over decay_episodes."""
    if decay_episodes <= 0:
        return end
    frac = min(max(episode / decay_episodes, 0.0), 1.0)
    return start + (end - start) * frac


def greedy_index(q: np.ndarray) -> int:
    """argmax with ties broken toward the lowest index (deterministic)."""
    return int(np.argmax(q))


class Agent:
    """Base class: action set, epsilon-greedy choice, episode counter, RNG, state."""

    algo = "base"

    def __init__(self, cfg: dict, seed: int):
        self.cfg = dict(cfg)
        self.actions = ActionSet(cfg["actions"])
        self.n_actions = len(self.actions)
        self.gamma = float(cfg["gamma"])
        self.kappa = float(cfg["kappa"])
        self.rng = np.random.default_rng(seed)
        self.episode = 0  # training episodes finished
        self.steps = 0  # training transitions learned

    # -- to be provided by learners --------------------------------------------------------

    def q_values(self, obs) -> np.ndarray:
        raise NotImplementedError

    def learn(self, obs, action, reward, next_obs, terminal, next_action=None) -> None:
        raise NotImplementedError

    # -- shared ------------------------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        c = self.cfg
        return linear_epsilon(self.episode, c["epsilon_start"], c["epsilon_end"],
                              c["epsilon_decay_episodes"])

    def act(self, obs, greedy: bool = False) -> int:
        if not greedy and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.n_actions))
        return greedy_index(self.q_values(obs))

    def end_episode(self) -> dict:
        self.episode += 1
        return {}

    # Built from the configuration, not learned: never part of a checkpoint, so a
    # checkpoint holds only learned and random state and survives changes to these helpers.
    DERIVED = ("cfg", "actions", "features", "disc")

    def get_state(self) -> dict:
        """Everything needed to continue bit for bit (deep copies)."""
        return copy.deepcopy({k: v for k, v in self.__dict__.items() if k not in self.DERIVED})

    def apply_config(self, cfg: dict) -> None:
        """Take this configuration's scalar hyper-parameters (after loading another run's
        learned state, e.g. [train] init_from); the learned arrays stay as they are."""
        self.cfg = dict(cfg)
        self.gamma = float(cfg["gamma"])
        self.kappa = float(cfg["kappa"])
        self.sarsa = cfg.get("target") == "sarsa"

    def set_state(self, state: dict) -> None:
        self.__dict__.update(copy.deepcopy({k: v for k, v in state.items()
                                            if k not in self.DERIVED}))
