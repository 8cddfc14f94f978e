"""A run's checkpoint (RUN/checkpoint.npz): agent state, random state, counters, metrics
rows, config (qoselm_mj.statefile: arrays + JSON, no pickle).

An old checkpoint.pkl is read by statefile.read_plain_pickle, which interprets the
pickle's opcodes itself and rebuilds only plain data and arrays of plain dtypes; nothing
is unpickled.  Whether a checkpoint fits its run is build.check_checkpoint's and
build.restore_agent's question; here it is checked for structure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .run_layout import RunError, RunLayout, one_line
from .run_metrics import row_problem
from .run_records import Records

CHECKPOINT_VERSION = 2


class RunCheckpoint:
    def __init__(self, layout: RunLayout, records: Records, explain):
        """explain(state): for a checkpoint the records do not name, raise the reason it
        does not fit the run where one is found (RunDir's own checks), else return."""
        self.layout = layout
        self.records = records
        self.explain = explain

    def save(self, state: dict) -> None:
        from ..statefile import StateFileError, encode

        state = dict(state, version=CHECKPOINT_VERSION)
        state["rows"] = [{k: _plain(v) for k, v in row.items()} for row in state["rows"]]
        try:
            data = encode(state)
        except StateFileError as e:
            raise RuntimeError(f"internal error: checkpoint not storable: {e}") from None
        self.records.put(self.layout.checkpoint_path, data, suffix=".npz")
        legacy = self.layout.legacy_checkpoint_path
        if legacy.is_file():  # an old pickle, outdated once it lands
            self.records.put(legacy, None)

    def load(self) -> dict | None:
        """The checkpoint {agent, rows, task_random, config, ...}, checked for structure
        (None if the run has none yet)."""
        from ..statefile import StateFileError, load

        p, legacy = self.layout.checkpoint_path, self.layout.legacy_checkpoint_path
        if p.exists() or p.is_symlink():
            try:
                self.layout.regular(p, "checkpoint", 64 * 2**30)
                state = load(p)
            except StateFileError as e:
                raise RunError(f"{one_line(e)} (a damaged or foreign checkpoint)") from None
        elif legacy.exists() or legacy.is_symlink():
            state = self._load_legacy()
        else:
            return None
        where = p if p.exists() else legacy
        state = _check_structure(state, where)
        try:
            self.records.verify(where)
        except RunError:
            self.explain(state)  # another run's: say how it differs, if it can
            raise
        return state

    def _load_legacy(self):
        """An old checkpoint.pkl, read without unpickling (statefile.read_plain_pickle:
        plain data and numpy arrays of plain dtypes, nothing that runs code)."""
        from ..statefile import StateFileError, read_plain_pickle

        p = self.layout.legacy_checkpoint_path
        self.layout.regular(p, "checkpoint", 64 * 2**30)
        try:
            return read_plain_pickle(p)
        except StateFileError as e:
            raise RunError(f"{one_line(e)} (an old or foreign checkpoint; this version "
                           f"cannot restore it: train again)") from None


def _check_structure(state, p: Path) -> dict:
    """`state`, if it has a checkpoint's structure (RunError naming what is wrong)."""
    if not isinstance(state, dict):
        raise RunError(f"{p}: not a checkpoint (a {type(state).__name__}, not a table)")
    version = state.get("version")
    if version not in (1, CHECKPOINT_VERSION):
        raise RunError(f"{p}: checkpoint version {version!r} is not {CHECKPOINT_VERSION}")
    missing = [k for k in ("agent", "rows", "task_random", "config") if k not in state]
    if missing:
        raise RunError(f"{p}: not a checkpoint (missing {', '.join(missing)})")
    if not isinstance(state["agent"], dict) or not isinstance(state["config"], dict):
        raise RunError(f"{p}: not a checkpoint (agent and config must be tables)")
    rows = state["rows"]
    if not isinstance(rows, list):
        raise RunError(f"{p}: damaged checkpoint: rows is not a list")
    for i, row in enumerate(rows):
        problem = row_problem(row, i + 1)
        if problem:
            raise RunError(f"{p}: damaged checkpoint: metrics row {i + 1}: {problem}")
    episode = state["agent"].get("episode")
    if isinstance(episode, bool) or not isinstance(episode, int) or episode < len(rows):
        raise RunError(f"{p}: damaged checkpoint: agent.episode = {episode!r} with "
                       f"{len(rows)} episodes in its metrics rows")
    _check_task_random(state["task_random"], p)
    return state


def _check_task_random(tr, p: Path) -> None:
    if tr is None:
        return
    from ..statefile import StateFileError, check_generator_state

    try:  # numpy trusts the index `pos`: a crafted one crashes the process
        check_generator_state(tr, "task_random", legacy=True)
    except StateFileError as e:
        raise RunError(f"{p}: damaged checkpoint: {e}") from None
    try:
        np.random.RandomState().set_state(tr)
    except (TypeError, ValueError, KeyError, IndexError) as e:
        raise RunError(f"{p}: damaged checkpoint: task_random: {one_line(e)}") from None


def _plain(v):
    """A metrics value as a plain Python scalar (numpy scalars are not stored as such)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v
