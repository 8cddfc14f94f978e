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

from ...world.actions import ActionSet
from ..options import ALGO_KEYS, check_settings


def eq1_target(q_sa, reward, q_next, kappa: float, gamma: float, terminal):
    """Eq. 1: Q(s,a) + kappa [R(s,a) + gamma Q(s', a') - Q(s,a)].

    On a terminal transition (collision or goal) there is no future: Q(s', a') = 0.
    A time-limit cut is not terminal and bootstraps from s'.  Works on scalars and on
    numpy arrays of transitions alike.
    """
    return q_sa + kappa * td_error(q_sa, reward, q_next, gamma, terminal)


def td_error(q_sa, reward, q_next, gamma: float, terminal):
    """The bracket of eq. 1, the TD error: R(s,a) + gamma Q(s', a') - Q(s,a), with
    Q(s', a') = 0 on a terminal transition (scalars or arrays, as eq1_target)."""
    if np.ndim(terminal) == 0:
        future = 0.0 if terminal else gamma * q_next
    else:
        future = np.where(terminal, 0.0, gamma * np.asarray(q_next))
    return reward + future - q_sa


def r_squared(y, fitted) -> float | None:
    """R^2 = 1 - SS_res / SS_tot of the fitted values on the targets y (the training
    precision of a refit); None where the targets are all equal."""
    sst = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum((y - fitted) ** 2)) / sst if sst > 0 else None


def next_q(Q2, next_action, sarsa: bool):
    """Q(s', a') of eq. 1: a' is the greedy next action (max over Q(s', .)), or with sarsa
    the next action taken (the paper's literal form; greedy where none was taken).

    One transition: Q2 (n_actions,), next_action an int or None -> float.  Many: Q2
    (n, n_actions), next_action (n,) with -1 for none -> (n,) array.
    """
    Q2 = np.asarray(Q2)
    if Q2.ndim == 1:
        return float(Q2[next_action] if sarsa and next_action is not None else Q2.max())
    if not sarsa:
        return Q2.max(1)
    a2 = np.where(next_action >= 0, next_action, Q2.argmax(1))
    return Q2[np.arange(len(Q2)), a2]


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

    def __init__(self, cfg: dict, seed: int, actions=None):
        self._check(cfg)
        self.cfg = dict(cfg)
        self._outcome = None  # set_outcome(): how the running training episode ended
        # actions: another action set (len() and command(i)) for another environment,
        # e.g. the learners' DiscreteActions; default the robot's ActionSet.
        self.actions = actions if actions is not None else ActionSet(cfg["actions"])
        self.n_actions = len(self.actions)
        self._take_scalars(cfg)
        self.rng = np.random.default_rng(seed)
        self.episode = 0  # training episodes finished
        self.steps = 0  # training transitions learned
        self._td_abs = 0.0  # sum of |TD error| (eq. 1's bracket) over this episode's updates
        self._td_n = 0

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

    def record_td_error(self, delta) -> None:
        """Add TD errors R + gamma Q(s', a') - Q(s, a) (scalar or array) to this episode's."""
        if isinstance(delta, float):  # the per-step case: no array round trip
            self._td_abs += abs(delta)
            self._td_n += 1
            return
        d = np.abs(np.asarray(delta, dtype=np.float64))
        self._td_abs += float(d.sum())
        self._td_n += int(d.size)

    def set_outcome(self, outcome: str | None) -> None:
        """How the training episode about to be closed by end_episode() ended (the
        episode loop's outcome: the robot task's "success" / "collision" / "timeout"; a
        Gymnasium task's info["outcome"] or "terminated" / "truncated" / "cut"); read by
        return_floor "success", which counts "success" only.  Call it before end_episode."""
        self._outcome = outcome

    def _take_outcome(self) -> str | None:
        """The outcome set_outcome() gave for this episode (None if none), and forget it."""
        outcome, self._outcome = self._outcome, None
        return outcome

    def end_episode(self) -> dict:
        """Close a training episode; returns its statistics (mean |TD error| at least)."""
        self.episode += 1
        td = self._td_abs / self._td_n if self._td_n else None
        self._td_abs, self._td_n = 0.0, 0
        return {"td_error": td}

    # -- state ------------------------------------------------------------------------------
    #
    # A state is a plain tree: nested dicts of numpy arrays, Python scalars (int, float, bool),
    # strings, None and lists of those -- nothing that needs code to rebuild, so a checkpoint
    # can be stored without pickle.  Things built from the configuration (feature map, action
    # set, discretiser) are never part of it.

    def get_state(self) -> dict:
        """Everything learned or random, as a plain tree of copies (continues bit for bit)."""
        return {"algo": self.algo, "episode": int(self.episode), "steps": int(self.steps),
                "rng": rng_state(self.rng), "td_abs": float(self._td_abs),
                "td_n": int(self._td_n), **self._learned_state()}

    def set_state(self, state: dict) -> None:
        """Restore get_state() output; raises ValueError if it does not fit this agent."""
        if not isinstance(state, dict):
            raise ValueError(f"agent: expected a table, got {type(state).__name__}")
        if state.get("algo") != self.algo:
            raise ValueError(f"agent: the state is of a {state.get('algo')!r} agent, "
                             f"this is {self.algo!r}")
        check_state(self._state_template(), state)
        for k in ("episode", "steps", "td_n"):  # counters: whole numbers, not 1.5 or -5
            v = state[k]
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) \
                    or not 0 <= v < 2**62:
                raise ValueError(f"agent.{k}: {v!r} is not a count")
        bad = _not_finite(state, "agent") or (
            "agent.td_abs" if not np.isfinite(float(state["td_abs"])) else None)
        if bad:
            raise ValueError(f"{bad}: holds NaN or infinite values")
        self.episode = int(state["episode"])
        self.steps = int(state["steps"])
        self.rng = make_rng(state["rng"])
        self._td_abs, self._td_n = float(state["td_abs"]), int(state["td_n"])
        self._set_learned_state(state)

    VARIABLE: tuple = ()  # state entries of varying length (None or an array)

    def _state_template(self) -> dict:
        template = self.get_state()
        for k in self.VARIABLE:  # entries whose length varies: the agent checks them
            template[k] = None
        return template

    def _learned_state(self) -> dict:
        raise NotImplementedError

    def _set_learned_state(self, state: dict) -> None:
        raise NotImplementedError

    def apply_config(self, cfg: dict) -> None:
        """Take this configuration's scalar hyper-parameters (after loading another run's
        learned state, e.g. [train] init_from); the learned arrays stay as they are."""
        self._check(cfg)
        self.cfg = dict(cfg)
        self._take_scalars(cfg)

    def _check(self, cfg) -> None:
        """ValueError (agent.KEY ...) unless `cfg` passes the [agent] checks of this
        algorithm (learn.options, the ones config makes: a plain dict is checked too)."""
        if self.algo in ALGO_KEYS:
            check_settings(self.algo, cfg)

    def _take_scalars(self, cfg: dict) -> None:
        """eq. 1's gamma and kappa, and which a' its target uses (max or SARSA's next)."""
        self.gamma = float(cfg["gamma"])
        self.kappa = float(cfg["kappa"])
        self.sarsa = cfg.get("target") == "sarsa"


def _not_finite(node, where: str) -> str | None:
    """Where a state tree's arrays (weights, tables, buffers) hold a NaN or an infinity
    (None if nowhere)."""
    if isinstance(node, dict):
        for k, v in node.items():
            bad = _not_finite(v, f"{where}.{k}")
            if bad:
                return bad
    elif isinstance(node, list):
        for i, v in enumerate(node):
            bad = _not_finite(v, f"{where}[{i}]")
            if bad:
                return bad
    elif isinstance(node, np.ndarray):
        if node.dtype.kind in "fc" and not np.all(np.isfinite(node)):
            return where
    return None  # (scalars may be NaN: a statistic not computed yet, e.g. fit_r2)


def rng_state(rng: np.random.Generator) -> dict:
    """A numpy Generator's state as a plain (JSON-able) tree."""
    return copy.deepcopy(rng.bit_generator.state)


def make_rng(state: dict) -> np.random.Generator:
    """The Generator whose state is `state` (from rng_state); only numpy's bit generators."""
    from ...statefile import check_generator_state

    check_generator_state(state, "agent.rng")  # a crafted index crashes numpy (no error)
    bg = getattr(np.random, state["bit_generator"])()
    try:
        bg.state = state
    except (TypeError, ValueError, KeyError) as e:
        raise ValueError(f"bad random generator state: {e}") from None
    return np.random.Generator(bg)


def check_state(template, state, where: str = "agent") -> None:
    """Raise ValueError unless `state` has the keys, types and array shapes of `template`.

    Arrays must match in dtype kind and shape.  Where the template holds None (something
    not there yet, e.g. a swarm before its first search) the state may hold None or an
    array; the agent checks that array itself.
    """
    if isinstance(template, dict):
        if not isinstance(state, dict):
            raise ValueError(f"{where}: expected a table, got {type(state).__name__}")
        missing = [str(k) for k in template if k not in state]
        extra = [str(k) for k in state if k not in template]
        if missing or extra:
            parts = ([f"missing {', '.join(missing)}"] if missing else []) + \
                    ([f"unexpected {', '.join(extra)}"] if extra else [])
            raise ValueError(f"{where}: {'; '.join(parts)}")
        for k, v in template.items():
            check_state(v, state[k], f"{where}.{k}")
    elif isinstance(template, np.ndarray):
        if not isinstance(state, np.ndarray):
            raise ValueError(f"{where}: expected an array, got {type(state).__name__}")
        if state.dtype.kind != template.dtype.kind or state.shape != template.shape:
            raise ValueError(f"{where}: expected a {template.dtype} array of shape "
                             f"{template.shape}, got {state.dtype} {state.shape}")
    elif template is None:
        if state is not None and not isinstance(state, np.ndarray):
            raise ValueError(f"{where}: expected nothing or an array, got {type(state).__name__}")
    elif isinstance(template, list):
        if not isinstance(state, list):
            raise ValueError(f"{where}: expected a list, got {type(state).__name__}")
    elif isinstance(template, bool):
        if not isinstance(state, (bool, np.bool_)):
            raise ValueError(f"{where}: expected true or false, got {state!r}")
    elif isinstance(template, (int, float)):
        if isinstance(state, bool) or not isinstance(state, (int, float, np.integer, np.floating)):
            raise ValueError(f"{where}: expected a number, got {state!r}")
    elif isinstance(template, str):
        if not isinstance(state, str):
            raise ValueError(f"{where}: expected a string, got {state!r}")
        if where.endswith(".algo") and state != template:
            raise ValueError(f"{where}: the state is of a {state!r} agent, this is {template!r}")


def check_rows(value, trailing, where: str, kind: str = "f") -> None:
    """For a None-in-template entry: None, or an array of shape (k, *trailing)."""
    if value is None:
        return
    if value.dtype.kind != kind or value.ndim != 1 + len(trailing) or value.shape[1:] != tuple(trailing):
        raise ValueError(f"{where}: expected an array of shape (k, {', '.join(map(str, trailing))}), "
                         f"got {value.dtype} {value.shape}")
