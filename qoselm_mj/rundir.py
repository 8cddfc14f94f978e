"""The run directory: what a training run leaves behind, written so a kill never corrupts it.

    RUN/config.toml         the resolved configuration, and in its [provenance] table the
                            machine and software stack the run ran on (qoselm_mj.provenance)
    RUN/metrics.csv         one row per finished episode (rewritten whole, atomically)
    RUN/episodes/NNNNNN.npz trajectories of episode N: training and greedy rollouts
                            (pose, MuJoCo qpos/qvel per control step, actions, the
                            agent's Q values at each decision, rewards)
    RUN/checkpoint.pkl      agent state, random states, counters and the metrics rows
    RUN/status.json         episodes done / planned, complete or not

Order of writes after each episode: trajectories, checkpoint, metrics, status.  Each is a
temporary file renamed into place, so after a kill (even -9) every file is whole, and the
checkpoint is the truth: resuming rewrites metrics.csv from it and redoes anything after.
"""

from __future__ import annotations

import csv
import io
import json
import os
import pickle
import re
import shutil
from pathlib import Path

import numpy as np

from .config import PROVENANCE_TABLE, ConfigError, read_toml, to_toml
from .fileio import atomic_path, write_text

METRIC_FIELDS = (
    "episode", "steps", "return", "success", "collision", "timeout", "path_length",
    "shortest_length", "path_error", "greedy_steps", "greedy_return", "greedy_success",
    "greedy_collision", "greedy_path_length", "greedy_path_error", "epsilon", "td_error",
    "wall_s",
)
CHECKPOINT_VERSION = 1


class RunError(ValueError):
    """A run directory problem (one-line message)."""


class RunDir:
    def __init__(self, path):
        self.path = Path(path)

    # -- layout ------------------------------------------------------------------------------

    @property
    def config_path(self):
        return self.path / "config.toml"

    @property
    def metrics_path(self):
        return self.path / "metrics.csv"

    @property
    def checkpoint_path(self):
        return self.path / "checkpoint.pkl"

    @property
    def status_path(self):
        return self.path / "status.json"

    @property
    def episodes_dir(self):
        return self.path / "episodes"

    def episode_path(self, episode: int) -> Path:
        return self.episodes_dir / f"{episode:06d}.npz"

    # What a run directory may hold (anything else makes --force refuse to delete it).
    LAYOUT = re.compile(r"^(config\.toml|metrics\.csv|checkpoint\.pkl|status\.json|episodes|"
                        r"arenas|report\.html|video_.*\.(mp4|gif)|paths.*\.png|\..*\.part.*)$")

    def is_run(self) -> bool:
        """A directory whose config.toml is a run configuration (not any config.toml)."""
        if not self.config_path.is_file():
            return False
        try:
            cfg = read_toml(self.config_path)
        except ConfigError:
            return False
        from .config import ALGOS

        return cfg.get("algo") in ALGOS and all(isinstance(cfg.get(k), dict)
                                                for k in ("env", "agent", "train"))

    # -- creation ------------------------------------------------------------------------------

    def create(self, cfg: dict, force: bool = False) -> None:
        """Make a fresh run directory (refuses to replace anything but a run directory)."""
        p = self.path
        if p.exists():
            if not force:
                raise RunError(f"{p}: already exists (use --resume to continue it or --force "
                               f"to start over)")
            if not p.is_dir():
                raise RunError(f"{p}: exists and is not a directory")
            entries = list(p.iterdir())
            if entries and not self.is_run():
                raise RunError(f"{p}: is not a run directory; refusing to delete it")
            foreign = sorted(e.name for e in entries if not self.LAYOUT.match(e.name))
            if foreign:
                raise RunError(f"{p}: holds files a run does not write ({', '.join(foreign[:3])}"
                               f"{', ...' if len(foreign) > 3 else ''}); refusing to delete it")
            shutil.rmtree(p)
        try:
            p.mkdir(parents=True)
            # config.toml first: a directory killed right here is still a (resumable) run.
            write_text(self.config_path, to_toml({**cfg, PROVENANCE_TABLE: _provenance()}))
            self.episodes_dir.mkdir()
        except OSError as e:
            raise RunError(f"{p}: cannot create: {e.strerror or e}") from None

    def _read_config_file(self) -> dict:
        if not self.path.is_dir():
            raise RunError(f"{self.path}: no such run directory")
        if not self.is_run():
            raise RunError(f"{self.path}: not a run directory (no config.toml)")
        try:
            return read_toml(self.config_path)
        except ConfigError as e:
            raise RunError(str(e)) from None

    def load_config(self) -> dict:
        """The run's settings (without the [provenance] record)."""
        doc = self._read_config_file()
        doc.pop(PROVENANCE_TABLE, None)
        return doc

    def load_provenance(self) -> dict:
        """The machine and stack recorded at creation ({} for runs made before it was)."""
        p = self._read_config_file().get(PROVENANCE_TABLE)
        return dict(p) if isinstance(p, dict) else {}

    def note_provenance(self, key: str, value: str) -> None:
        """Add one line to the [provenance] record (e.g. a resume on another stack)."""
        doc = self._read_config_file()
        prov = doc.setdefault(PROVENANCE_TABLE, {})
        if isinstance(prov, dict):
            prov[key] = str(value)
            write_text(self.config_path, to_toml(doc))

    # -- per-episode outputs -----------------------------------------------------------------------

    def save_episode(self, episode: int, rollouts: dict) -> None:
        """rollouts: {'train': Rollout, 'greedy': Rollout or None}."""
        arrays = {}
        for kind, r in rollouts.items():
            if r is None:
                continue
            for k, v in r.arrays().items():
                arrays[f"{kind}_{k}"] = v
        self.episodes_dir.mkdir(exist_ok=True)
        with atomic_path(self.episode_path(episode), suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)
                f.flush()
                os.fsync(f.fileno())

    def load_episode(self, episode: int) -> dict:
        p = self.episode_path(episode)
        if not p.is_file():
            raise RunError(f"{self.path}: no trajectory for episode {episode}")
        with np.load(p) as z:
            return {k: z[k] for k in z.files}

    def save_checkpoint(self, state: dict) -> None:
        state = dict(state, version=CHECKPOINT_VERSION)
        with atomic_path(self.checkpoint_path) as tmp:
            with open(tmp, "wb") as f:
                pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
                f.flush()
                os.fsync(f.fileno())

    def load_checkpoint(self) -> dict | None:
        if not self.checkpoint_path.is_file():
            return None
        try:
            with open(self.checkpoint_path, "rb") as f:
                state = pickle.load(f)
        except Exception as e:  # a checkpoint is written atomically; this is real damage
            raise RunError(f"{self.checkpoint_path}: unreadable checkpoint: {e}") from None
        if state.get("version") != CHECKPOINT_VERSION:
            raise RunError(f"{self.checkpoint_path}: checkpoint version "
                           f"{state.get('version')} is not {CHECKPOINT_VERSION}")
        return state

    def write_metrics(self, rows: list[dict]) -> None:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: _fmt(row.get(k)) for k in METRIC_FIELDS})
        write_text(self.metrics_path, buf.getvalue())

    def read_metrics(self) -> list[dict]:
        if not self.metrics_path.is_file():
            raise RunError(f"{self.path}: no metrics.csv (the run has not finished an episode)")
        with open(self.metrics_path, newline="") as f:
            return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]

    def write_status(self, done: int, planned: int) -> None:
        write_text(self.status_path, json.dumps(
            {"episodes_done": done, "episodes_planned": planned, "complete": done >= planned},
            indent=2) + "\n")

    def status(self) -> dict:
        if not self.status_path.is_file():
            return {"episodes_done": 0, "episodes_planned": None, "complete": False}
        return json.loads(self.status_path.read_text())


def _provenance() -> dict:
    from .provenance import collect

    return collect()


def _fmt(v):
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
