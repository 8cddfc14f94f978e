"""The agents' options: the `[agent]` section of a run configuration and the hyper-parameters
of the learners (`QOSELM(env, **hyper)`), in one table and one frozen type.

Each setting has one name, default, unit, range and doc line (`AGENT_OPTIONS`); each
algorithm has one list of the settings it reads, in the order of its `[agent]` section
(`ALGO_KEYS`), and the few defaults that differ from the table's (`ALGO_DEFAULTS`).
`AgentOptions` is the checked set of values of one algorithm; `check_settings` is the one
check (each value against its row, then the rules that tie two settings together,
`_check_together`).  `config` builds `AGENT_DEFAULTS` from here and validates a run's
`[agent]` by building an `AgentOptions`; the agents call `check_settings` on the mapping
they are built from (a plain dict on the Python API), so the rules below are the only ones.

Every message starts with the setting as the configuration names it: ``agent.KEY must be
in [lo, hi], got X``.

This module imports only the world's options table (`world.options`, a leaf) at import
time; the two settings whose values other modules define (`actions`: `world.actions`,
`activation`: `learn.elm`) read them when a value is checked.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

from ..world.options import Option

# The algorithms, in the order the command line lists them.
ALGOS = ("q-oselm", "pso-elm", "pso-elm-batch", "td", "q-oselm-loo", "q-oselm-ensemble")
# The algorithms whose hidden layer may be radial-basis (activation "rbf", their own
# hidden-layer code); the others use learn.elm's ACTIVATIONS only.
RBF_ALGOS = ("q-oselm", "q-oselm-loo")
INF = math.inf


@dataclass(frozen=True)
class AgentOption(Option):
    """One agent setting: `world.options.Option` with the `[agent]` section's wording
    (``agent.KEY must be in [0, inf], got -1``: an end is printed as written here, an
    unbounded one as inf), true / false settings, and choices that another module defines
    (`choices_from`: 'actions' or 'activation', read when a value is checked)."""

    choices_from: str = ""

    def range_text(self) -> str:
        def end(x):
            return ("inf" if x > 0 else "-inf") if math.isinf(x) else f"{x}"

        return (f"{'(' if self.low_open else '['}{end(self.low)}, {end(self.high)}"
                f"{')' if self.high_open else ']'}")

    def problem(self, value) -> str | None:
        if isinstance(self.default, bool):
            return None if _is_bool(value) else f"must be true or false, got {value!r}"
        return super().problem(value)

    def canonical(self, value):
        why = self.problem(value)
        if why is not None:
            raise ValueError(f"agent.{self.name} {why}")
        if isinstance(self.default, bool):
            return bool(value)
        return super().canonical(value)


def _is_bool(v) -> bool:
    return isinstance(v, bool) or (hasattr(v, "dtype") and getattr(v, "shape", None) == ()
                                   and v.dtype.kind == "b")


def _o(name, default, doc, unit="", low=-INF, high=INF, low_open=False, high_open=False,
       choices=(), choices_from=""):
    return AgentOption(name, default, unit, doc, low=low, high=high, low_open=low_open,
                       high_open=high_open, choices=choices, choices_from=choices_from)


# The table: every agent setting, in the order the checks read them (the numbers, then the
# choices).  A default here is every algorithm's but those of ALGO_DEFAULTS.
AGENT_OPTIONS: dict[str, AgentOption] = {o.name: o for o in (
    _o("gamma", 0.95, "discount factor of eq. 1 (paper sec. 4.1)", low=0, high=1,
       low_open=True, high_open=True),
    _o("kappa", 0.7, "learning factor of eq. 1 (paper sec. 4.1)", low=0, high=1,
       low_open=True),
    _o("epsilon_start", 0.2, "exploration rate of the first training episode", low=0, high=1),
    _o("epsilon_end", 0.0, "exploration rate after the decay", low=0, high=1),
    _o("epsilon_decay_episodes", 10, "training episodes of the linear decay from "
       "epsilon_start to epsilon_end", "episodes", low=0),
    _o("n_hidden", 32, "hidden nodes of the ELM", "nodes", low=1, high=4096),
    _o("n_sectors", 5, "features 'sectors': sectors of the fan ahead", "sectors", low=1,
       high=360),
    _o("sector_span", 180.0, "features 'sectors': the angle of the fan ahead they span",
       "deg", low=0, high=360, low_open=True),
    _o("near", 1.5, "features 'sectors': proximity scale", "m", low=0, low_open=True),
    _o("alpha", 0.01, "ridge term: the ridge start P0 = I / alpha, the batch fits' "
       "regulariser", low=0, high=1e6),
    _o("weight_scale", 1.0, "hidden weights and biases drawn in [-scale, scale]", low=0,
       high=1e6, low_open=True),
    _o("rbf_width", 1.0, "activation 'rbf': the node widths b_i are drawn around this value",
       low=0, high=1e6, low_open=True),
    _o("forgetting", 1.0, "OS-ELM forgetting factor (1: none)", low=0, high=1,
       low_open=True),
    _o("target_sync", 100, "control steps between copies of the frozen target network",
       "steps", low=1),
    _o("refit_rounds", 5, "fitted-Q rounds of the refit after each episode", "rounds",
       low=0),
    _o("trace_lambda", 0.0, "beyond the paper: > 0 makes the refit's targets lambda-returns",
       low=0, high=1),
    _o("max_samples", 6000, "transitions the store keeps for the refit", "transitions",
       low=1, high=10_000_000),
    _o("n_particles", 70, "particles of the swarm (paper: 70 with 10 obstacles, 80 with 14)",
       "particles", low=1),
    _o("pso_iterations", 10, "U_max: iterations of one swarm search (eq. 2-3)",
       "iterations", low=1),
    _o("pso_rounds", 2, "pso-elm-batch: swarm searches per refit (each with fresh eq. 1 "
       "targets)", "rounds", low=0),
    _o("swarm_every", 1, "search after every k-th training episode", "episodes", low=1),
    _o("swarm_patience", 0, "stop searching after this many searches in a row that changed "
       "nothing (0: never stop)", "searches", low=0),
    _o("swarm_tol", 0.0, "relative RMSE gain the swarm's best needs to replace the layer",
       low=0),
    _o("swarm_samples", 0, "beyond the paper: the swarm's fitness on at most this many "
       "stored transitions, evenly spaced over the store (0: all of them, Step 3)",
       "transitions", low=0),
    _o("fit_rounds", 0, "pso-elm-batch: fitted-Q rounds after the searches, with the chosen "
       "hidden layer (no swarm)", "rounds", low=0),
    _o("c1", 2.0, "cognitive coefficient of eq. 2 (paper: 2)", low=0, high=100),
    _o("c2", 2.0, "social coefficient of eq. 2 (paper: 2)", low=0, high=100),
    _o("inertia_start", 0.9, "inertia weight of eq. 2 at the first iteration", low=0, high=2),
    _o("inertia_end", 0.4, "inertia weight of eq. 2 at the last iteration", low=0, high=2),
    _o("weight_bound", 1.0, "particle coordinates (hidden weights) in [-bound, bound]",
       low=0, high=1e6, low_open=True),
    _o("validation_fraction", 0.3, "pso-elm-batch: chance that a transition is held out for "
       "the swarm's fitness", low=0, high=1, high_open=True),
    _o("bearing_bins", 8, "td: bins of the goal's bearing", "bins", low=1, high=360),
    _o("range_near", 0.45, "td: an obstacle group (ahead, left, right) is 'near' within this "
       "distance", "m", low=0, low_open=True),
    _o("range_mid", 1.0, "td: ... 'mid' within this one, 'far' beyond", "m", low=0,
       low_open=True),
    _o("q_init", 0.01, "td: Q initialised uniformly in [0, q_init] (Step 1)", low=0,
       high=1e6),
    _o("loo_alpha_min", 1e-4, "q-oselm-loo: smallest ridge term of the log grid PRESS "
       "chooses from", low=0, high=1e6, low_open=True),
    _o("loo_alpha_max", 100.0, "q-oselm-loo: largest ridge term of the grid", low=0,
       high=1e6, low_open=True),
    _o("loo_alphas", 13, "q-oselm-loo: ridge terms in the grid", "values", low=1, high=200),
    _o("n_members", 5, "q-oselm-ensemble: Q-OSELMs on different random hidden layers",
       "members", low=1, high=64),
    _o("greedy_average", 0.0, "beyond the paper: > 0 makes the greedy policy follow a Polyak "
       "average of the output weights after each refit, B_greedy <- tau B_greedy + "
       "(1 - tau) B (0: greedy follows B)", low=0, high=1, high_open=True),
    _o("q_offset", 0.0, "prior Q value (0: the paper); > 0 is optimistic"),
    _o("episode_refit", True, "re-initialise from the stored transitions after each episode"),
    _o("target", "max", "eq. 1's a': 'max' the greedy one; 'sarsa' the next action taken "
       "(the paper's Q(s', a'))", choices=("max", "sarsa")),
    _o("features", "sectors", "what the ELM learners see: 'sectors' of the fan ahead; 'raw' "
       "every beam", choices=("sectors", "raw")),
    _o("init", "ridge", "'ridge' the start P0 = I / alpha; 'paper' a batch start from the "
       "first n_hidden samples", choices=("ridge", "paper")),
    _o("ensemble_explore", "member", "q-oselm-ensemble: training episodes follow one member "
       "drawn at random ('member') or are epsilon-greedy on the members' mean ('epsilon')",
       choices=("member", "epsilon")),
    _o("return_floor", "none", "beyond the paper: refit targets no lower than the return the "
       "stored episode earned ('terminal': episodes that ended at a goal or collision; "
       "'any': cut ones too; 'auto': 'any' while no stored reward is negative, else "
       "'terminal'; 'success': only episodes that reached the goal)",
       choices=("none", "terminal", "any", "auto", "success")),
    _o("actions", "arc3", "the discrete action set (world.actions)", choices_from="actions"),
    _o("activation", "sigmoid", "the hidden layer's activation (learn.elm; 'rbf' for "
       "q-oselm and q-oselm-loo)", choices_from="activation"),
)}

# Which settings each algorithm reads, in the order of its [agent] section (a saved
# config.toml writes them in this order).
_COMMON = ("gamma", "kappa", "actions", "epsilon_start", "epsilon_end",
           "epsilon_decay_episodes")
_ELM_INPUT = ("features", "n_sectors", "sector_span", "near")  # agents.features.FeatureMap
_Q_OSELM = _COMMON + _ELM_INPUT + (
    "n_hidden", "activation", "alpha", "init", "weight_scale", "rbf_width", "forgetting",
    "target", "target_sync", "q_offset", "episode_refit", "refit_rounds", "trace_lambda",
    "return_floor", "greedy_average", "max_samples")
_SWARM = ("n_particles", "pso_iterations", "c1", "c2", "inertia_start", "inertia_end",
          "weight_bound")  # the swarm of sec. 2.2 / 2.6 (eq. 2-3)
ALGO_KEYS: dict[str, tuple[str, ...]] = {
    "q-oselm": _Q_OSELM,
    # Q-OSELM's learner whose hidden layer the swarm chooses (sec. 3: "replace the learning
    # framework of Q-OSELM with PSO-ELM"), fitness on the training samples (Step 3).
    "pso-elm": _Q_OSELM + _SWARM + ("swarm_every", "swarm_patience", "swarm_tol",
                                       "swarm_samples"),
    # The batch reading: a PSO-optimised batch ELM refitted after each episode.
    "pso-elm-batch": _COMMON + _ELM_INPUT + _SWARM + (
        "n_hidden", "activation", "alpha", "validation_fraction", "max_samples", "target",
        "pso_rounds", "fit_rounds", "q_offset"),
    "td": _COMMON + ("target", "bearing_bins", "range_near", "range_mid", "q_init"),
    # Beyond the paper: Q-OSELM on a large hidden layer whose ridge term is chosen by
    # closed-form leave-one-out error (PRESS) at every refit (agents.q_loo).
    "q-oselm-loo": _Q_OSELM + ("loo_alpha_min", "loo_alpha_max", "loo_alphas"),
    # Beyond the paper: an ensemble of Q-OSELMs on different random hidden layers
    # (agents.q_ensemble).
    "q-oselm-ensemble": _Q_OSELM + ("n_members", "ensemble_explore"),
}
# The defaults that differ from the table's, per algorithm.
ALGO_DEFAULTS: dict[str, dict] = {
    "pso-elm-batch": {"n_hidden": 64},
    "td": {"epsilon_start": 0.3, "epsilon_decay_episodes": 60},
    "q-oselm-loo": {"n_hidden": 256},
}


def agent_defaults(algo: str) -> dict:
    """{setting: default} of `algo`, in the order of its [agent] section (a new dict)."""
    own = ALGO_DEFAULTS.get(algo, {})
    return {k: own.get(k, AGENT_OPTIONS[k].default) for k in _keys(algo)}


def _keys(algo: str) -> tuple[str, ...]:
    try:
        return ALGO_KEYS[algo]
    except (KeyError, TypeError):
        raise ValueError(f"unknown algorithm {algo!r}; choose one of "
                         f"{', '.join(ALGOS)}") from None


def option(algo: str, name: str) -> AgentOption:
    """The row of `name` as `algo` reads it: the choices another module defines filled in."""
    row = AGENT_OPTIONS[name]
    if row.choices_from == "actions":
        from ..world.actions import ACTION_SETS

        return dataclasses.replace(row, choices=tuple(ACTION_SETS))
    if row.choices_from == "activation":
        from .elm import ACTIVATIONS

        rbf = ("rbf",) if algo in RBF_ALGOS else ()
        return dataclasses.replace(row, choices=tuple(ACTIVATIONS) + rbf)
    return row


def check_settings(algo: str, values: Mapping) -> None:
    """ValueError (its message starts with agent.KEY) unless every setting of `algo` that
    `values` holds is in its row's range or choices and the settings agree with each other.
    Keys `algo` does not read are not looked at (an ensemble's members are built from the
    ensemble's mapping); a rule that ties two settings applies where `values` holds both."""
    keys = set(_keys(algo))
    for name in AGENT_OPTIONS:
        if name in keys and name in values:
            option(algo, name).canonical(values[name])
    _check_together(algo, values)


def _check_together(algo: str, v: Mapping) -> None:
    """The rules that tie two settings (or a setting and the algorithm) together."""
    def has(*names):
        return all(n in v and n in ALGO_KEYS[algo] for n in names)

    if has("alpha", "init") and v["alpha"] == 0 and v["init"] == "ridge":
        raise ValueError("agent.alpha = 0 needs agent.init = 'paper' (the ridge start P0 = "
                         "I/alpha needs alpha > 0)")
    if has("loo_alpha_min", "loo_alpha_max") and v["loo_alpha_max"] < v["loo_alpha_min"]:
        raise ValueError("agent.loo_alpha_max must be at least agent.loo_alpha_min")
    if algo == "q-oselm-ensemble" and has("init") and v["init"] != "ridge":
        raise ValueError("agent.init: q-oselm-ensemble supports 'ridge' only")
    if has("range_near", "range_mid") and v["range_mid"] <= v["range_near"]:
        raise ValueError("agent.range_mid must be larger than agent.range_near")


class AgentOptions(Mapping):
    """A checked set of one algorithm's agent settings (ranges as in AGENT_OPTIONS).

    `AgentOptions("td")` is td's defaults; `AgentOptions("q-oselm", {"n_hidden": 64})` or
    `AgentOptions("q-oselm", n_hidden=64)` set some, each value checked and converted to its
    default's type (ValueError naming the first bad one as agent.KEY; TypeError for a key
    the algorithm does not read).  Frozen; a read-only mapping in the order of the
    algorithm's [agent] section (`dict(opts)` is that section) whose values are also
    attributes (`opts.n_hidden`)."""

    __slots__ = ("algo", "_values")

    def __init__(self, algo: str = "q-oselm", values: Mapping | None = None, /, **more):
        keys = _keys(algo)
        given = {**(values or {}), **more}
        unknown = sorted(set(given) - set(keys))
        if unknown:
            raise TypeError(f"unknown agent option(s) {', '.join(unknown)} for algo {algo} "
                            f"(known: {', '.join(sorted(keys))})")
        merged = {**agent_defaults(algo), **given}
        check_settings(algo, merged)
        canon = {k: option(algo, k).canonical(v) for k, v in merged.items()}
        object.__setattr__(self, "algo", algo)
        object.__setattr__(self, "_values", canon)

    @classmethod
    def of(cls, algo: str, values: Mapping | None = None, /, **more) -> "AgentOptions":
        """The same as the constructor (as EnvOptions.of)."""
        return cls(algo, values, **more)

    def __getitem__(self, name):
        return self._values[name]

    def __iter__(self):
        return iter(self._values)

    def __len__(self):
        return len(self._values)

    def __getattr__(self, name):
        try:
            return object.__getattribute__(self, "_values")[name]
        except KeyError:
            raise AttributeError(f"{self.algo} has no agent option {name!r}") from None

    def __setattr__(self, name, value):
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __delattr__(self, name):
        raise dataclasses.FrozenInstanceError(f"cannot delete field {name!r}")

    def __eq__(self, other):
        if isinstance(other, AgentOptions):
            return self.algo == other.algo and self._values == other._values
        return NotImplemented

    def __hash__(self):
        return hash((self.algo, tuple(self._values.items())))

    def __reduce__(self):  # copy.copy / deepcopy build it again (its slots are frozen)
        return (type(self), (self.algo, self._values))

    def __repr__(self):
        inner = ", ".join(f"{k}={v!r}" for k, v in self._values.items())
        return f"AgentOptions({self.algo!r}, {inner})"

    def replace(self, **changes) -> "AgentOptions":
        """A copy with `changes` (checked again)."""
        return AgentOptions(self.algo, self._values, **changes)

    def as_dict(self) -> dict:
        """{name: value} in the algorithm's order (the [agent] section of a configuration)."""
        return dict(self._values)


def _check_the_table() -> None:
    for algo, keys in ALGO_KEYS.items():
        missing = [k for k in keys if k not in AGENT_OPTIONS]
        stray = set(ALGO_DEFAULTS.get(algo, {})) - set(keys)
        if missing or stray or len(set(keys)) != len(keys):
            raise ImportError(f"ALGO_KEYS[{algo!r}]: every key once, each a row of "
                              f"AGENT_OPTIONS, and ALGO_DEFAULTS' among them "
                              f"({missing}, {sorted(stray)})")
    if tuple(ALGO_KEYS) != ALGOS:
        raise ImportError("ALGO_KEYS must list ALGOS, in its order")
    if set().union(*ALGO_KEYS.values()) != set(AGENT_OPTIONS):
        raise ImportError("every row of AGENT_OPTIONS is read by an algorithm")


_check_the_table()


def options_table() -> str:
    """The table as Markdown lines (name, default, unit, range, algorithms, meaning)."""
    rows = ["| option | default | unit | range | algorithms | meaning |",
            "|---|---|---|---|---|---|"]
    for o in AGENT_OPTIONS.values():
        if o.choices_from:
            rng = f"see `{o.choices_from}`"
        elif o.choices:
            rng = " / ".join(o.choices)
        elif isinstance(o.default, bool):
            rng = "true / false"
        else:
            rng = o.range_text()
        algos = ", ".join(a for a in ALGOS if o.name in ALGO_KEYS[a])
        own = [f"{a}: {d[o.name]!r}" for a, d in ALGO_DEFAULTS.items() if o.name in d]
        default = f"{o.default!r}" + (f" ({', '.join(own)})" if own else "")
        rows.append(f"| `{o.name}` | {default} | {o.unit} | {rng} | {algos} | {o.doc} |")
    return "\n".join(rows)
