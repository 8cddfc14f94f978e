"""The training options: the `[train]` section of a run configuration, in one table.

Each option has one name, default, unit, range (numbers) and doc line (`TRAIN_OPTIONS`);
`config` builds `TRAIN_DEFAULTS` from it (every key's type is its default's, checked when a
file or flag is merged) and checks a run's `[train]` with `check_train`: the ranges, then
the one rule that ties two settings together (`hold_greedy`).  The training loop reads the
values by name from the run's configuration.

This module imports only the world's options table (`world.options`, a leaf) at import
time (`config`, a ground module, imports it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..world.options import Option


@dataclass(frozen=True)
class TrainOption(Option):
    """One `[train]` option: `world.options.Option` (default, unit, meaning; a number's
    range) with the configuration's wording (``train.KEY must be in [0, 200], got 300``:
    closed ends, an unbounded one printed as inf) and true / false and free-text settings,
    whose type (checked when a file or flag is merged) is all there is to check."""

    def range_text(self) -> str:
        return f"[{self.low:g}, {self.high:g}]"

    def problem(self, value) -> str | None:
        if isinstance(self.default, (bool, str)):
            return None
        return super().problem(value)


def _t(name, default, doc, unit="", low=-math.inf, high=math.inf):
    return TrainOption(name, default, unit, doc, low=low, high=high)


TRAIN_OPTIONS: dict[str, TrainOption] = {o.name: o for o in (
    _t("greedy_eval", True, "a greedy episode after each training episode"),
    _t("save_trajectories", True, "keep each episode's trajectory (RUN/episodes/), which "
       "render and trace read"),
    _t("stop_on_convergence", False, "end the run once 5 greedy successes in a row "
       "happened"),
    _t("init_from", "", "a run directory whose trained agent to start from"),
    _t("random_obstacles", 0, "> 0: a new random arena with this many boxes every episode "
       "(what fits a 10 x 10 m arena)", "boxes", low=0, high=200),
    _t("arena_seed", 0, "episode k uses arena seed arena_seed + k", low=0),
    _t("tensorboard", "", "a folder: TensorBoard event files in FOLDER/<run name> (tblog)"),
    _t("hold_greedy", False, "beyond the paper: the run's model is the last agent whose "
       "greedy evaluation reached the goal; a failing evaluation is replaced by that "
       "model's (training.hold)"),
)}

TRAIN_DEFAULTS: dict = {name: o.default for name, o in TRAIN_OPTIONS.items()}


def check_train(train: dict) -> None:
    """ValueError naming the first bad `[train]` value as train.KEY: the hold rule, then
    each number's range (the values already have their default's type)."""
    _check_hold(train)
    for name, o in TRAIN_OPTIONS.items():
        if name in train:
            why = o.problem(train[name])
            if why is not None:
                raise ValueError(f"train.{name} {why}")


def _check_hold(train: dict) -> None:
    """train.hold_greedy picks its model by the greedy evaluations of one arena."""
    if not train.get("hold_greedy"):
        return
    if not train["greedy_eval"]:
        raise ValueError("train.hold_greedy needs train.greedy_eval = true (the held model "
                         "is chosen by the greedy evaluations)")
    if train["random_obstacles"]:
        raise ValueError("train.hold_greedy does not combine with train.random_obstacles > 0 "
                         "(each episode has another arena: a success in one says nothing "
                         "about the next)")


def options_table() -> str:
    """The table as Markdown lines (name, default, unit, range, meaning): for the docs."""
    rows = ["| option | default | unit | range | meaning |", "|---|---|---|---|---|"]
    for o in TRAIN_OPTIONS.values():
        rng = "" if isinstance(o.default, (bool, str)) else o.range_text()
        rows.append(f"| `{o.name}` | {o.default!r} | {o.unit} | {rng} | {o.doc} |")
    return "\n".join(rows)
