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

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ALGOS = ("q-oselm", "pso-elm", "td")


class ConfigError(ValueError):
    """A configuration problem (one-line message)."""


ENV_DEFAULTS = {
    "time_limit": 60.0,
    "control_timestep": 0.25,
    "n_beams": 16,
    "fov": 360.0,
    "cutoff": 4.0,
    "influence": 1.0,
    "dead_band": 0.002,
    "goal_cone": 45.0,
    "obstacle_cone": 45.0,
    "start_noise": 0.0,
    "heading_noise": 0.0,
    "goal_bonus": 0.0,  # not in the paper: extra reward on reaching the goal
}

# Shared by all agents.
COMMON_AGENT = {
    "gamma": 0.95,  # discount factor (paper sec. 4.1)
    "kappa": 0.7,  # learning factor of eq. 1 (paper sec. 4.1)
    "actions": "arc3",  # discrete action set, see agents.actions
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

AGENT_DEFAULTS = {
    "q-oselm": {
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
        "max_samples": 6000,
    },
    "pso-elm": {
        **COMMON_AGENT,
        **ELM_INPUT,
        "n_hidden": 64,
        "activation": "sigmoid",
        "alpha": 0.01,
        "n_particles": 70,  # paper: 70 (10 obstacles) and 80 (14 obstacles)
        "pso_iterations": 10,  # U_max per refit
        "c1": 2.0,
        "c2": 2.0,
        "inertia_start": 0.9,
        "inertia_end": 0.4,
        "weight_bound": 1.0,  # particle coordinates in [-bound, bound]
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


def validate(cfg: dict) -> None:
    a, e = cfg["agent"], cfg["env"]
    if cfg["episodes"] < 1:
        raise ConfigError(f"episodes must be at least 1, got {cfg['episodes']}")
    if cfg["seed"] < 0:
        raise ConfigError(f"seed must be >= 0, got {cfg['seed']}")
    if not 0 < a["gamma"] < 1:
        raise ConfigError(f"agent.gamma must be in (0, 1), got {a['gamma']}")
    if not 0 < a["kappa"] <= 1:
        raise ConfigError(f"agent.kappa must be in (0, 1], got {a['kappa']}")
    if a.get("target") not in ("max", "sarsa"):
        raise ConfigError(f"agent.target must be 'max' or 'sarsa', got {a.get('target')!r}")
    if e["time_limit"] <= 0 or e["control_timestep"] <= 0:
        raise ConfigError("env.time_limit and env.control_timestep must be positive")
    for k in ("n_hidden", "n_particles", "pso_iterations", "pso_rounds"):
        if k in a and a[k] < 1:
            raise ConfigError(f"agent.{k} must be at least 1, got {a[k]}")
    if "alpha" in a and a["alpha"] < 0:
        raise ConfigError(f"agent.alpha must be >= 0, got {a['alpha']}")
    if cfg["algo"] == "pso-elm" and a.get("activation") == "rbf":
        raise ConfigError("agent.activation = 'rbf' is for q-oselm; PSO-ELM particles code "
                          "additive nodes (weights and biases in [-bound, bound])")
    from .agents.actions import ACTION_SETS

    if a["actions"] not in ACTION_SETS:
        raise ConfigError(f"agent.actions must be one of {', '.join(ACTION_SETS)}, "
                          f"got {a['actions']!r}")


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
