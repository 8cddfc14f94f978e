"""Run configuration: paper defaults, a TOML file, and `--set section.key=value` flags.

A configuration is a two-level mapping: top-level run keys (algo, scenario, episodes,
seed) and the sections ``env``, ``agent`` and ``train``.  Defaults below are the paper's
where it gives a value (gamma 0.95, kappa 0.7, c1 = c2 = 2, 70 / 80 particles) and
documented choices elsewhere.  Every key and its type is known, so a typo in a file or a
flag is an error, never silently ignored.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

from .errors import QoselmError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

# The [env] settings, ENV_DEFAULTS (re-exported here), are the options of
# qoselm_mj.world.options: name, default, unit, range and meaning there, their one source;
# a run's [env] is checked by building an EnvOptions (_validate_env).
from .world.options import ENV_DEFAULTS, EnvOptions  # noqa: F401

ALGOS = ("q-oselm", "pso-elm", "pso-elm-batch", "td", "q-oselm-loo", "q-oselm-ensemble")


# A run's config.toml also records the machine and stack it ran on in this table
# (qoselm_mj.training.provenance).  It is a record, not a setting: a config file that holds it (a
# run's config.toml passed as --config) is read without it.
PROVENANCE_TABLE = "provenance"


class ConfigError(QoselmError, ValueError):
    """A configuration problem (one-line message)."""


# Shared by all agents.
COMMON_AGENT = {
    "gamma": 0.95,  # discount factor (paper sec. 4.1)
    "kappa": 0.7,  # learning factor of eq. 1 (paper sec. 4.1)
    "actions": "arc3",  # discrete action set, see world.actions
    "epsilon_start": 0.2,
    "epsilon_end": 0.0,
    "epsilon_decay_episodes": 10,
}

# How the ELM learners see an observation (agents.features.FeatureMap).
ELM_INPUT = {
    "features": "sectors",  # or "raw": every beam
    "n_sectors": 5,
    "sector_span": 180.0,  # degrees of the fan ahead used by "sectors"
    "near": 1.5,  # metres: proximity scale of "sectors"
}

Q_OSELM = {
    **COMMON_AGENT,
    **ELM_INPUT,
    "n_hidden": 32,
    "activation": "sigmoid",
    "alpha": 0.01,  # ridge start P0 = I / alpha
    "init": "ridge",  # or "paper": batch start from the first n_hidden samples
    "weight_scale": 1.0,
    "rbf_width": 1.0,  # activation "rbf": node widths b_i around this value
    "forgetting": 1.0,
    "target": "max",  # or "sarsa" (the paper's Q(s', a') with the next action taken)
    "target_sync": 100,  # control steps between copies of the frozen target network
    "q_offset": 0.0,  # prior Q value (0 = the paper); > 0 is optimistic
    "episode_refit": True,  # re-initialise from the stored transitions after each episode
    "refit_rounds": 5,
    "trace_lambda": 0.0,  # > 0 (beyond the paper): refit targets are lambda-returns
    # Beyond the paper: refit targets no lower than the return the stored episode earned
    # ("terminal": episodes that ended at a goal or collision; "any": cut ones too; "auto":
    # "any" while no stored reward is negative, else "terminal"; "success": only episodes
    # that reached the goal, the robot task's success).
    "return_floor": "none",
    # Beyond the paper: > 0 makes the greedy policy follow a Polyak average of the output
    # weights after each refit, B_greedy <- tau B_greedy + (1 - tau) B (0: greedy follows B).
    "greedy_average": 0.0,
    "max_samples": 6000,
}

# The swarm of sec. 2.2 / 2.6 (eq. 2-3).
SWARM = {
    "n_particles": 70,  # paper: 70 (10 obstacles) and 80 (14 obstacles)
    "pso_iterations": 10,  # U_max per search
    "c1": 2.0,
    "c2": 2.0,
    "inertia_start": 0.9,
    "inertia_end": 0.4,
    "weight_bound": 1.0,  # particle coordinates in [-bound, bound]
}

AGENT_DEFAULTS = {
    "q-oselm": Q_OSELM,
    # Q-OSELM's learner whose hidden layer the swarm chooses (sec. 3: "replace the learning
    # framework of Q-OSELM with PSO-ELM"), fitness on the training samples (Step 3).
    "pso-elm": {
        **Q_OSELM,
        **SWARM,
        "swarm_every": 1,  # search after every k-th training episode
        "swarm_patience": 0,  # stop searching after this many searches in a row that changed
        # nothing (0: never stop)
        "swarm_tol": 0.0,  # relative RMSE gain the swarm's best needs to replace the layer
    },
    # Beyond the paper: Q-OSELM on a large hidden layer whose ridge term is chosen by
    # closed-form leave-one-out error (PRESS) at every refit (agents.q_loo).
    "q-oselm-loo": {
        **Q_OSELM,
        "n_hidden": 256,
        "loo_alpha_min": 1e-4,  # the log grid of ridge terms PRESS chooses from
        "loo_alpha_max": 100.0,
        "loo_alphas": 13,
    },
    # Beyond the paper: an ensemble of Q-OSELMs on different random hidden layers; training
    # episodes follow one member drawn at random (agents.q_ensemble).
    "q-oselm-ensemble": {
        **Q_OSELM,
        "n_members": 5,
        "ensemble_explore": "member",  # or "epsilon": epsilon-greedy on the members' mean
    },
    # The batch reading: a PSO-optimised batch ELM refitted after each episode.
    "pso-elm-batch": {
        **COMMON_AGENT,
        **ELM_INPUT,
        **SWARM,
        "n_hidden": 64,
        "activation": "sigmoid",
        "alpha": 0.01,
        "validation_fraction": 0.3,
        "max_samples": 6000,
        "target": "max",
        "pso_rounds": 2,  # swarm searches per refit (each with fresh eq. 1 targets)
        "fit_rounds": 0,  # then fitted-Q rounds with the chosen hidden layer (no swarm)
        "q_offset": 0.0,
    },
    "td": {
        **COMMON_AGENT,
        "epsilon_start": 0.3,
        "epsilon_decay_episodes": 60,
        "target": "max",
        "bearing_bins": 8,
        "range_near": 0.45,  # metres: obstacle bins near / mid / far
        "range_mid": 1.0,
        "q_init": 0.01,  # Step 1: Q initialised uniformly in [0, q_init]
    },
}

TRAIN_DEFAULTS = {
    "greedy_eval": True,  # a greedy episode after each training episode
    "save_trajectories": True,
    "stop_on_convergence": False,  # end the run once 5 greedy successes in a row happened
    "init_from": "",  # a run directory whose trained agent to start from
    "random_obstacles": 0,  # > 0: a new random arena with this many boxes every episode
    "arena_seed": 0,  # episode k uses arena seed arena_seed + k
    "tensorboard": "",  # a folder: TensorBoard event files in FOLDER/<run name> (tblog)
}

RUN_DEFAULTS = {"algo": "q-oselm", "scenario": "paper_fig7", "episodes": 60, "seed": 0}


def defaults(algo: str) -> dict:
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    return {
        **RUN_DEFAULTS,
        "algo": algo,
        "env": dict(ENV_DEFAULTS),
        "agent": copy.deepcopy(AGENT_DEFAULTS[algo]),
        "train": dict(TRAIN_DEFAULTS),
    }


def _coerce(where: str, value, like):
    """Check/convert `value` to the type of the default `like`."""
    if isinstance(like, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    if isinstance(like, int):
        try:
            v = int(value) if not isinstance(value, float) or value.is_integer() else None
        except (TypeError, ValueError):
            v = None
        if v is None or isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return v
    if isinstance(like, float):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
        if isinstance(value, bool) or not math.isfinite(v):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return v
    if isinstance(like, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported setting")


def merge(cfg: dict, updates: dict, source: str) -> dict:
    """Apply a nested mapping of updates, checking every key and type."""
    out = copy.deepcopy(cfg)
    for k, v in updates.items():
        if k in ("env", "agent", "train"):
            if not isinstance(v, dict):
                raise ConfigError(f"{source}: [{k}] must be a table")
            for kk, vv in v.items():
                if kk not in out[k]:
                    known = ", ".join(sorted(out[k]))
                    raise ConfigError(f"{source}: unknown key {k}.{kk} for algo "
                                      f"{out['algo']} (known: {known})")
                out[k][kk] = _coerce(f"{source}: {k}.{kk}", vv, out[k][kk])
        elif k in RUN_DEFAULTS:
            if k == "algo":
                continue  # handled by resolve()
            out[k] = _coerce(f"{source}: {k}", v, RUN_DEFAULTS[k])
        else:
            raise ConfigError(f"{source}: unknown key {k!r} (known: algo, scenario, episodes, "
                              f"seed, [env], [agent], [train])")
    return out


def read_toml(path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such config file")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML: {e}") from None


def parse_sets(items) -> dict:
    """['agent.n_hidden=64', 'episodes=10'] -> nested dict (values parsed as TOML scalars)."""
    out: dict = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE")
        key, raw = item.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        parts = key.split(".")
        if len(parts) == 1:
            out[parts[0]] = value
        elif len(parts) == 2:
            out.setdefault(parts[0], {})
            if not isinstance(out[parts[0]], dict):
                raise ConfigError(f"--set {item!r}: {parts[0]} is not a section")
            out[parts[0]][parts[1]] = value
        else:
            raise ConfigError(f"--set {item!r}: keys are KEY or SECTION.KEY")
    return out


def resolve(algo=None, config_file=None, sets=None, **run) -> dict:
    """Defaults for the algorithm, then the TOML file, then --set flags, then run flags."""
    file_cfg = read_toml(config_file) if config_file else {}
    file_cfg.pop(PROVENANCE_TABLE, None)
    set_cfg = parse_sets(sets)
    chosen = algo or set_cfg.get("algo") or file_cfg.get("algo") or RUN_DEFAULTS["algo"]
    if not isinstance(chosen, str):
        raise ConfigError(f"algo must be a string, got {chosen!r}")
    cfg = defaults(chosen)
    if file_cfg:
        cfg = merge(cfg, file_cfg, str(config_file))
    if set_cfg:
        cfg = merge(cfg, set_cfg, "--set")
    flags = {k: v for k, v in run.items() if v is not None}
    if flags:
        cfg = merge(cfg, flags, "flags")
    validate(cfg)
    return cfg


# Value rules: key -> (low, high, low_open, high_open); None is unbounded.  The [env]
# section's are the options table's (qoselm_mj.world.options), checked by _validate_env.
_RANGES = {
    "agent.gamma": (0, 1, True, True),
    "agent.kappa": (0, 1, True, False),
    "agent.epsilon_start": (0, 1, False, False),
    "agent.epsilon_end": (0, 1, False, False),
    "agent.epsilon_decay_episodes": (0, None, False, False),
    "agent.n_hidden": (1, 4096, False, False),
    "agent.n_sectors": (1, 360, False, False),
    "agent.sector_span": (0, 360, True, False),
    "agent.near": (0, None, True, False),
    "agent.alpha": (0, 1e6, False, False),
    "agent.weight_scale": (0, 1e6, True, False),
    "agent.rbf_width": (0, 1e6, True, False),
    "agent.forgetting": (0, 1, True, False),
    "agent.target_sync": (1, None, False, False),
    "agent.refit_rounds": (0, None, False, False),
    "agent.trace_lambda": (0, 1, False, False),
    "agent.max_samples": (1, 10_000_000, False, False),
    "agent.n_particles": (1, None, False, False),
    "agent.pso_iterations": (1, None, False, False),
    "agent.pso_rounds": (0, None, False, False),
    "agent.swarm_every": (1, None, False, False),
    "agent.swarm_patience": (0, None, False, False),
    "agent.swarm_tol": (0, None, False, False),
    "agent.fit_rounds": (0, None, False, False),
    "agent.c1": (0, 100, False, False),
    "agent.c2": (0, 100, False, False),
    "agent.inertia_start": (0, 2, False, False),
    "agent.inertia_end": (0, 2, False, False),
    "agent.weight_bound": (0, 1e6, True, False),
    "agent.validation_fraction": (0, 1, False, True),
    "agent.bearing_bins": (1, 360, False, False),
    "agent.range_near": (0, None, True, False),
    "agent.range_mid": (0, None, True, False),
    "agent.q_init": (0, 1e6, False, False),
    "agent.loo_alpha_min": (0, 1e6, True, False),
    "agent.loo_alpha_max": (0, 1e6, True, False),
    "agent.loo_alphas": (1, 200, False, False),
    "agent.n_members": (1, 64, False, False),
    "agent.greedy_average": (0, 1, False, True),
    "train.random_obstacles": (0, 200, False, False),  # what fits a 10 x 10 m arena
    "train.arena_seed": (0, None, False, False),
}
_CHOICES = {
    "agent.target": ("max", "sarsa"),
    "agent.features": ("sectors", "raw"),
    "agent.init": ("ridge", "paper"),
    "agent.ensemble_explore": ("member", "epsilon"),
    "agent.return_floor": ("none", "terminal", "any", "auto", "success"),
}


def validate(cfg: dict) -> None:
    """Every setting's type was checked on merge; here every value's range and choice."""
    from .learn.elm import ACTIVATIONS
    from .world.actions import ACTION_SETS

    a = cfg["agent"]
    if cfg["episodes"] < 1:
        raise ConfigError(f"episodes must be at least 1, got {cfg['episodes']}")
    if cfg["seed"] < 0:
        raise ConfigError(f"seed must be >= 0, got {cfg['seed']}")
    _validate_env(cfg["env"])
    for key, (lo, hi, lo_open, hi_open) in _RANGES.items():
        sec, k = key.split(".")
        if k not in cfg[sec]:
            continue
        v = cfg[sec][k]
        bad = ((lo is not None and (v <= lo if lo_open else v < lo))
               or (hi is not None and (v >= hi if hi_open else v > hi)))
        if bad:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
            raise ConfigError(f"{key} must be in {rng}, got {v!r}")
    choices = dict(_CHOICES, **{"agent.actions": tuple(ACTION_SETS)})
    activations = tuple(ACTIVATIONS) + (("rbf",) if cfg["algo"] in ("q-oselm", "q-oselm-loo")
                                        else ())
    choices["agent.activation"] = activations
    for key, allowed in choices.items():
        sec, k = key.split(".")
        if k in cfg[sec] and cfg[sec][k] not in allowed:
            raise ConfigError(f"{key} must be one of {', '.join(allowed)}, got {cfg[sec][k]!r}")
    if cfg["algo"] in ("q-oselm", "pso-elm", "q-oselm-loo", "q-oselm-ensemble") \
            and a["alpha"] == 0 and a["init"] == "ridge":
        raise ConfigError("agent.alpha = 0 needs agent.init = 'paper' (the ridge start P0 = "
                          "I/alpha needs alpha > 0)")
    if cfg["algo"] == "q-oselm-loo" and a["loo_alpha_max"] < a["loo_alpha_min"]:
        raise ConfigError("agent.loo_alpha_max must be at least agent.loo_alpha_min")
    if cfg["algo"] == "q-oselm-ensemble" and a["init"] != "ridge":
        raise ConfigError("agent.init: q-oselm-ensemble supports 'ridge' only")
    if cfg["algo"] == "td" and a["range_mid"] <= a["range_near"]:
        raise ConfigError("agent.range_mid must be larger than agent.range_near")


def _validate_env(env: dict) -> None:
    """[env] is valid when it builds an EnvOptions (whose messages start with the option's
    name); a ConfigError names the key as env.NAME."""
    try:
        EnvOptions.of(env)
    except ValueError as e:
        raise ConfigError(f"env.{e}") from None


def to_toml(cfg: dict) -> str:
    """Serialise a resolved configuration as TOML (scalars and one level of tables)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = [f"{k} = {val(v)}" for k, v in cfg.items() if not isinstance(v, dict)]
    for k, v in cfg.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {val(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
