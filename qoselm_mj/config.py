"""Run configuration: paper defaults, a TOML file, and `--set section.key=value` flags.

A configuration is a two-level mapping: top-level run keys (algo, scenario, episodes,
seed) and the sections ``env``, ``agent`` and ``train``.  Defaults are the paper's where it
gives a value (gamma 0.95, kappa 0.7, c1 = c2 = 2, 70 / 80 particles) and documented
choices elsewhere; ``[env]``'s are the options table of `qoselm_mj.world.options`,
``[agent]``'s that of `qoselm_mj.learn.options`, ``[train]``'s that of
`qoselm_mj.training.options`, each with its checks.  Every key and its
type is known, so a typo in a file or a flag is an error, never silently ignored.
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

# The algorithms (ALGOS, re-exported here) and their [agent] settings: see AGENT_DEFAULTS.
from .learn.options import ALGOS, AgentOptions, agent_defaults

# The [train] settings, TRAIN_DEFAULTS (re-exported here), are the options of
# qoselm_mj.training.options (name, default, unit, range and meaning there); a run's
# [train] is checked by its check_train (_validate_train).
from .training.options import TRAIN_DEFAULTS, check_train  # noqa: F401


# A run's config.toml also records the machine and stack it ran on in this table
# (qoselm_mj.training.provenance).  It is a record, not a setting: a config file that holds it (a
# run's config.toml passed as --config) is read without it.
PROVENANCE_TABLE = "provenance"


class ConfigError(QoselmError, ValueError):
    """A configuration problem (one-line message)."""


# The [agent] settings of each algorithm, AGENT_DEFAULTS, are the options of
# qoselm_mj.learn.options: name, default, unit, range, choices and meaning there, and which
# algorithm reads which, their one source; a run's [agent] is checked by building an
# AgentOptions (_validate_agent), the same check the agents make of a plain dict.
AGENT_DEFAULTS = {algo: agent_defaults(algo) for algo in ALGOS}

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


def validate(cfg: dict) -> None:
    """Every setting's type was checked on merge; here every value's range and choice."""
    if cfg["episodes"] < 1:
        raise ConfigError(f"episodes must be at least 1, got {cfg['episodes']}")
    if cfg["seed"] < 0:
        raise ConfigError(f"seed must be >= 0, got {cfg['seed']}")
    _validate_env(cfg["env"])
    _validate_agent(cfg["algo"], cfg["agent"])
    _validate_train(cfg["train"])


def _validate_train(train: dict) -> None:
    """[train] is valid when check_train (qoselm_mj.training.options) accepts it: the ranges
    and the hold rule, messages starting with train.KEY."""
    try:
        check_train(train)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def _validate_env(env: dict) -> None:
    """[env] is valid when it builds an EnvOptions (whose messages start with the option's
    name); a ConfigError names the key as env.NAME."""
    try:
        EnvOptions.of(env)
    except ValueError as e:
        raise ConfigError(f"env.{e}") from None


def _validate_agent(algo: str, agent: dict) -> None:
    """[agent] is valid when it builds an AgentOptions of the algorithm (whose messages start
    with agent.KEY: ranges, choices and the rules that tie two settings together)."""
    try:
        AgentOptions(algo, agent)
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e)) from None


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
