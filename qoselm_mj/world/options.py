"""The environment's options: the `[env]` section of a run configuration and the keyword
arguments of `qoselm_mj.load` and the Gymnasium face, in one table and one frozen type.

Each option has one name, default, unit, range and doc line (`ENV_OPTIONS`); `EnvOptions`
is the checked set of values that `load()`, the task (`Navigation`) and the reward read
by name.  `config` builds `ENV_DEFAULTS` from the table and validates a run's `[env]` by
building an `EnvOptions`, so the rules below are the only ones.

Two rules, one place each:

* Angles are in degrees everywhere (`fov`, `goal_cone`, `obstacle_cone`, `heading_noise`);
  the task converts `heading_noise` to radians where it draws a heading.
* `time_limit = inf` means no time limit (dm_control's own default), for `load()` and the
  Gymnasium face.  A run configuration (`config`) holds finite numbers only, for every
  key: a TOML file or `--set` value of inf or nan is refused there before any range is
  read (a training run's episodes must end).

This module imports nothing from the package at import time (`config`, a ground module,
imports it); the one check that needs the robot's model (the control step is a whole
number of physics steps) reads it when an `EnvOptions` is built.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

GOAL_REWARDS = ("cone", "progress", "geodesic")


@dataclass(frozen=True)
class Option:
    """One environment option: its default, unit, allowed values and what it means."""

    name: str
    default: float | int | str
    unit: str
    doc: str
    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False  # the low end itself is not allowed
    high_open: bool = False
    inf_ok: bool = False  # +inf is a value (time_limit: no limit)
    choices: tuple[str, ...] = ()  # a string option's values

    def range_text(self) -> str:
        """'(0, 90]', '[1, 360]', '(0, inf)': an infinite end is open unless inf is a value."""
        hi_open = self.high_open or (math.isinf(self.high) and not self.inf_ok)
        return (f"{'(' if self.low_open or math.isinf(self.low) else '['}{self.low:g}, "
                f"{self.high:g}{')' if hi_open else ']'}")

    def problem(self, value) -> str | None:
        """What is wrong with `value` for this option (a phrase after its name), or None."""
        if self.choices:
            if isinstance(value, str) and value in self.choices:
                return None
            return f"must be one of {', '.join(self.choices)}, got {value!r}"
        if _is_bool(value) or not _is_number(value):
            kind = "an integer" if isinstance(self.default, int) else "a number"
            return f"must be {kind}, got {value!r}"
        if isinstance(self.default, int) and not _is_integer(value):
            return f"must be an integer in {self.range_text()}, got {value!r}"
        f = float(value)
        if math.isnan(f) or (math.isinf(f) and not (self.inf_ok and f > 0)):
            return f"must be a finite number in {self.range_text()}, got {value!r}"
        if ((f <= self.low if self.low_open else f < self.low)
                or (f >= self.high if self.high_open else f > self.high)):
            return f"must be in {self.range_text()}, got {value!r}"
        return None

    def canonical(self, value):
        """`value` checked (ValueError naming the option) and as the default's type."""
        why = self.problem(value)
        if why is not None:
            raise ValueError(f"{self.name} {why}")
        if isinstance(self.default, str):
            return value
        return int(value) if isinstance(self.default, int) else float(value)


def _is_bool(v) -> bool:
    return isinstance(v, bool)  # (a numpy bool is no number either: its dtype kind is "b")


def _is_number(v) -> bool:
    if isinstance(v, (int, float)):
        return True
    try:  # numpy scalars (np.float32, np.int64, ...) without importing numpy here
        return hasattr(v, "dtype") and v.shape == () and v.dtype.kind in "iuf"
    except AttributeError:
        return False


def _is_integer(v) -> bool:
    return isinstance(v, int) or (hasattr(v, "dtype") and v.dtype.kind in "iu")


# The table: every environment option, in the order of the [env] section.
ENV_OPTIONS: dict[str, Option] = {o.name: o for o in (
    Option("time_limit", 60.0, "s", "episode length; inf: no limit (load() and the Gymnasium "
           "face; a run configuration holds finite numbers)", low=0, low_open=True,
           inf_ok=True),
    Option("control_timestep", 0.25, "s", "one decision: a whole number of 5 ms physics steps "
           "(0.25 s = 50); at most 10 s (1e9 s would be 2e11 physics steps a decision)",
           low=0, high=10.0, low_open=True),
    Option("n_beams", 16, "beams", "rangefinders in the fan", low=1, high=360),
    Option("fov", 360.0, "deg", "the angle the fan spans", low=0, high=360, low_open=True),
    Option("cutoff", 4.0, "m", "a beam's range", low=0, low_open=True),
    Option("influence", 1.0, "m", "clearance within which obstacles shape the reward (R_obs)",
           low=0, low_open=True),
    Option("dead_band", 0.002, "m", "distance change per control step below which a step is "
           "\"another movement state\"", low=0),
    Option("goal_cone", 45.0, "deg", "a step within this angle of the goal's direction moves "
           "toward it (R_goal)", low=0, high=90),
    Option("obstacle_cone", 45.0, "deg", "a step within this angle of the nearest obstacle's "
           "direction moves toward it (R_obs)", low=0, high=90),
    Option("start_noise", 0.0, "m", "uniform jitter of the start position (x and y)", low=0),
    Option("heading_noise", 0.0, "deg", "uniform jitter of the start heading", low=0,
           high=180),
    Option("goal_bonus", 0.0, "reward", "added on reaching the goal (not in the paper: 0)"),
    Option("goal_reward", "cone", "", "R_goal: 'cone' the paper's table; 'progress' in "
           "proportion to the change of distance; 'geodesic' the same along the shortest path "
           "around the obstacles", choices=GOAL_REWARDS),
    Option("progress_step", 0.125, "m", "progress that earns +0.5 with goal_reward 'progress' "
           "or 'geodesic'", low=0, low_open=True),
)}

ENV_DEFAULTS: dict = {name: o.default for name, o in ENV_OPTIONS.items()}


@dataclass(frozen=True)
class EnvOptions:
    """A checked set of environment options (units and ranges as in ENV_OPTIONS).

    `EnvOptions()` is the defaults; `EnvOptions(influence=0.3)` or `EnvOptions.of(mapping)`
    (which also converts each value to its default's type and names unknown keys) check
    every value and raise ValueError naming the first bad option: its message starts with
    the option's name."""

    time_limit: float = ENV_DEFAULTS["time_limit"]
    control_timestep: float = ENV_DEFAULTS["control_timestep"]
    n_beams: int = ENV_DEFAULTS["n_beams"]
    fov: float = ENV_DEFAULTS["fov"]
    cutoff: float = ENV_DEFAULTS["cutoff"]
    influence: float = ENV_DEFAULTS["influence"]
    dead_band: float = ENV_DEFAULTS["dead_band"]
    goal_cone: float = ENV_DEFAULTS["goal_cone"]
    obstacle_cone: float = ENV_DEFAULTS["obstacle_cone"]
    start_noise: float = ENV_DEFAULTS["start_noise"]
    heading_noise: float = ENV_DEFAULTS["heading_noise"]
    goal_bonus: float = ENV_DEFAULTS["goal_bonus"]
    goal_reward: str = ENV_DEFAULTS["goal_reward"]
    progress_step: float = ENV_DEFAULTS["progress_step"]

    def __post_init__(self):
        for name, option in ENV_OPTIONS.items():
            option.canonical(getattr(self, name))
        _check_physics_step(self.control_timestep)

    @classmethod
    def of(cls, values: Mapping | None = None, /, **more) -> "EnvOptions":
        """The options `values` (and `more`) set, the rest at their defaults; each value
        checked and converted to its default's type (TypeError for an unknown name)."""
        given = {**(values or {}), **more}
        unknown = sorted(set(given) - set(ENV_OPTIONS))
        if unknown:
            raise TypeError(f"unknown env option(s) {', '.join(unknown)} "
                            f"(known: {', '.join(sorted(ENV_OPTIONS))})")
        return cls(**{k: ENV_OPTIONS[k].canonical(v) for k, v in given.items()})

    def replace(self, **changes) -> "EnvOptions":
        """A copy with `changes` (checked as in `of`)."""
        return EnvOptions.of(self.as_dict(), **changes)

    def as_dict(self) -> dict:
        """{name: value} in the table's order (the [env] section of a run configuration)."""
        return dataclasses.asdict(self)


if [f.name for f in dataclasses.fields(EnvOptions)] != list(ENV_OPTIONS):
    raise ImportError("EnvOptions' fields must be ENV_OPTIONS' names, in its order")


def _check_physics_step(control_timestep: float) -> None:
    """ValueError unless a control step is a whole number of the robot's physics steps."""
    from .robot import robot_info

    dt = robot_info().timestep
    ratio = float(control_timestep) / dt
    if abs(ratio - round(ratio)) > 1e-6:
        raise ValueError(f"control_timestep must be a multiple of the {dt:g} s physics step, "
                         f"got {control_timestep!r}")


def options_table() -> str:
    """The table as Markdown lines (name, default, unit, range, meaning): for the docs."""
    rows = ["| option | default | unit | range | meaning |", "|---|---|---|---|---|"]
    for o in ENV_OPTIONS.values():
        rng = " / ".join(o.choices) if o.choices else o.range_text()
        rows.append(f"| `{o.name}` | {o.default!r} | {o.unit} | {rng} | {o.doc} |")
    return "\n".join(rows)
