"""A run's metrics (RUN/metrics.csv, one row per finished episode) and its status
(RUN/status.json: episodes done / planned, complete or not)."""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from .run_layout import RunError, RunLayout, one_line
from .run_records import Records

METRIC_FIELDS = (
    "episode", "steps", "return", "success", "collision", "timeout", "path_length",
    "shortest_length", "path_error", "greedy_steps", "greedy_return", "greedy_success",
    "greedy_collision", "greedy_path_length", "greedy_path_error", "epsilon", "td_error",
    "fit_r2", "wall_s",
)
# Columns written only by runs whose setting produces them ([train] hold_greedy: greedy_held,
# 1 where the episode's greedy columns are the held model's), after METRIC_FIELDS.
OPTIONAL_FIELDS = ("greedy_held",)
ALL_FIELDS = METRIC_FIELDS + OPTIONAL_FIELDS
_INT_FIELDS = {"episode", "steps", "greedy_steps"}
_BOOL_FIELDS = {"success", "collision", "timeout", "greedy_success", "greedy_collision",
                "greedy_held"}


def fields_of(rows: list[dict]) -> tuple:
    """metrics.csv's columns for these rows: METRIC_FIELDS, then the optional ones a row has."""
    return METRIC_FIELDS + tuple(k for k in OPTIONAL_FIELDS if any(k in r for r in rows))


class RunMetrics:
    def __init__(self, layout: RunLayout, records: Records):
        self.layout = layout
        self.records = records

    def write(self, rows: list[dict], sync: bool = True) -> None:
        """sync=False: no fsync (fileio.write_bytes), for the per-episode rewrite that a
        --resume rebuilds from the checkpoint."""
        buf = io.StringIO()
        fields = fields_of(rows)
        w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: format_cell(row.get(k)) for k in fields})
        self.records.put(self.layout.metrics_path, buf.getvalue().encode("utf-8"), sync=sync)

    def read(self) -> list[dict]:
        lay = self.layout
        p = lay.metrics_path
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{lay.path}: no metrics.csv (the run has not finished an episode)")
        text = lay.read_text(p, "metrics file")
        rows = _parse_metrics(p, text)
        self.records.verify(p, text.encode("utf-8"))
        if lay.status_path.exists() or lay.status_path.is_symlink():
            st = self.status()  # written after metrics.csv: never ahead, at most one behind
            done = st["episodes_done"]  # (and not behind once complete: the last write)
            if not done <= len(rows) <= done + (0 if st["complete"] else 1):
                raise RunError(f"{p}: {len(rows)} episodes, {lay.status_path.name} says "
                               f"{done} were done: not one run's records (another run's or "
                               f"an edited file)")
        return rows

    def write_status(self, done: int, planned: int, sync: bool = True) -> None:
        self.records.put(self.layout.status_path, (json.dumps(
            {"episodes_done": done, "episodes_planned": planned, "complete": done >= planned},
            indent=2) + "\n").encode("utf-8"), sync=sync)

    def status(self) -> dict:
        p = self.layout.status_path
        if not self.layout.present(p):
            return {"episodes_done": 0, "episodes_planned": None, "complete": False}
        st, text = self.layout.read_json(p, "status file", 2**20)

        def count(v, none_ok=False):
            return (v is None and none_ok) or (isinstance(v, int) and not isinstance(v, bool)
                                               and v >= 0)

        if not (isinstance(st, dict) and count(st.get("episodes_done"))
                and count(st.get("episodes_planned"), True)
                and isinstance(st.get("complete"), bool)):
            raise RunError(f"{p}: damaged: expected episodes_done, episodes_planned and "
                           f"complete")
        if st["complete"] != (st["episodes_planned"] is not None
                              and st["episodes_done"] >= st["episodes_planned"]):
            raise RunError(f"{p}: damaged: complete = {st['complete']} with "
                           f"{st['episodes_done']} of {st['episodes_planned']} episodes done")
        self.records.verify(p, text.encode("utf-8"))
        return st


def _parse_metrics(p, text: str) -> list[dict]:
    """The rows of metrics.csv's text, each checked (RunError naming the line)."""
    try:
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader, None)
        if header is None:
            raise RunError(f"{p}: damaged: empty file (no header)")
        unknown = [h for h in header if h not in ALL_FIELDS]
        if unknown or "episode" not in header or len(set(header)) != len(header):
            raise RunError(f"{p}: damaged: the header is not metrics.csv's "
                           f"({', '.join(header[:4])[:80]}...)")
        rows = []
        for cells in reader:
            n = reader.line_num
            if len(cells) != len(header):
                raise RunError(f"{p}:{n}: damaged: {len(cells)} fields, expected "
                               f"{len(header)} (a truncated or edited file)")
            row = {k: _parse(v) for k, v in zip(header, cells)}
            problem = row_problem(row, len(rows) + 1)
            if problem:
                raise RunError(f"{p}:{n}: damaged: {problem}")
            rows.append(row)
    except csv.Error as e:
        raise RunError(f"{p}: damaged: {one_line(e)}") from None
    return rows


def row_problem(row, episode: int) -> str | None:
    """Why a metrics row is not one (None if it is)."""
    if not isinstance(row, dict):
        return f"not a table ({type(row).__name__})"
    for k, v in row.items():
        if k not in ALL_FIELDS:
            return f"unknown column {str(k)[:40]!r}"
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            if not (k in _BOOL_FIELDS and isinstance(v, bool)):
                return f"{k} = {str(v)[:40]!r} is not a number"
        if isinstance(v, float) and not np.isfinite(v):
            return f"{k} = {v!r} is not a finite number"
        if k in _INT_FIELDS and (not isinstance(v, int) or v < 0):
            return f"{k} = {v!r} is not a count"
        if k in _BOOL_FIELDS and v not in (0, 1):
            return f"{k} = {v!r} is not 0 or 1"
    if row.get("episode") != episode:
        return f"episode {row.get('episode')!r} where {episode} was expected"
    return None


def format_cell(v):
    """A metrics value as metrics.csv writes it (the form two rows are compared in)."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if v != v:
            return ""
        return repr(v)
    return v


def _parse(v: str):
    if v == "":
        return None
    try:
        i = int(v)
        return i
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v
