"""TensorBoard event files of a training run: one set of scalars per finished episode.

    qoselm-mj train --scenario paper_fig7 --tensorboard runs/tb      # or [train] tensorboard
    tensorboard --logdir runs/tb

Events go to DIR/<run directory name>/, so one DIR holds many runs side by side (as SB3's
``tensorboard_log``).  The x axis (global step) of every scalar is the number of training
environment steps (control steps) taken so far; greedy evaluation episodes are not
counted, as SB3's ``num_timesteps`` does not count evaluation, so SB3 runs logged to the
same DIR share the axis.  Tags:

    train/return           return of the training (exploring, learning) episode
    train/episode_length   its control steps
    train/success          1 if it reached the goal
    train/epsilon          exploration rate of that episode
    train/td_error         mean |TD error| of its updates (eq. 1's bracket)
    greedy/return          the greedy evaluation episode after it
    greedy/episode_length
    greedy/success
    greedy/path_error      greedy path length / shortest - 1 (only when it succeeded)
    time/episode_wall_s    wall time of the episode pair (training + greedy)
    time/total_wall_s      wall time of the run so far (the sum over metrics.csv)
    time/episode           the training episode's number

A resumed run appends to the same folder; the writer marks the restart (``purge_step``)
so TensorBoard hides events past the checkpoint, and a run started again from scratch
hides the old ones: every step shows once.  Values are those of the metrics.csv row.
The writer is tensorboardX (``pip install 'qoselm-mj[tensorboard]'``); nothing else in
the package needs it.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from ..config import ConfigError

HINT = "pip install 'qoselm-mj[tensorboard]' (tensorboardX)"

# metrics.csv column -> tag
TAGS = (
    ("return", "train/return"),
    ("steps", "train/episode_length"),
    ("success", "train/success"),
    ("epsilon", "train/epsilon"),
    ("td_error", "train/td_error"),
    ("greedy_return", "greedy/return"),
    ("greedy_steps", "greedy/episode_length"),
    ("greedy_success", "greedy/success"),
    ("greedy_path_error", "greedy/path_error"),
    ("wall_s", "time/episode_wall_s"),
    ("episode", "time/episode"),
)


def summary_writer_class():
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        raise ConfigError(f"train.tensorboard needs tensorboardX: {HINT}") from None
    return SummaryWriter


class TensorBoardLog:
    """A per-episode hook: ``log(row)`` writes the row's scalars; ``close()`` at the end.

    logdir: the root folder (the run's events go to logdir/run_name).  rows: the metrics
    rows already in the run (a resumed run continues their step count).  The event file
    is opened on the first row, so a run rejected before its first episode leaves nothing.
    """

    def __init__(self, logdir, run_name: str, rows: list[dict] = ()):
        self._writer_class = summary_writer_class()  # a missing extra fails before training
        self.path = Path(logdir) / run_name
        self.steps = int(sum(int(r.get("steps") or 0) for r in rows))
        self.wall = float(sum(float(r.get("wall_s") or 0.0) for r in rows))
        self._resumed = bool(rows)
        self._w = None

    def _writer(self):
        if self._w is None:
            try:
                self.path.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise ConfigError(f"train.tensorboard: cannot create {self.path}: "
                                  f"{e.strerror or e}") from None
            # Events past the restart point are hidden by TensorBoard: after a resume those
            # of a killed writer beyond the checkpoint, after a fresh start all old ones.
            purge = self.steps + 1 if self._resumed else 0
            suffix = f".{os.getpid()}.{time.time_ns()}"  # never clobber an earlier file
            self._w = self._writer_class(str(self.path), purge_step=purge, flush_secs=30,
                                         filename_suffix=suffix)
        return self._w

    def __call__(self, row: dict) -> None:
        w = self._writer()
        self.steps += int(row.get("steps") or 0)
        self.wall += float(row.get("wall_s") or 0.0)
        for key, tag in TAGS:
            v = row.get(key)
            if v is None:
                continue
            v = float(v)
            if math.isfinite(v):
                w.add_scalar(tag, v, self.steps)
        w.add_scalar("time/total_wall_s", self.wall, self.steps)
        w.flush()

    def close(self) -> None:
        if self._w is not None:
            self._w.close()
            self._w = None


def episode_logger(cfg: dict, run_path, rows: list[dict]):
    """The TensorBoard hook of a run configured with [train] tensorboard, else None."""
    logdir = cfg.get("train", {}).get("tensorboard")
    if not logdir:
        return None
    name = Path(run_path).resolve().name
    return TensorBoardLog(logdir, name, rows)
