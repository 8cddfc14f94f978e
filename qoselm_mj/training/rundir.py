"""The run directory: what a training run leaves behind, written so a kill never corrupts it.

    RUN/config.toml         the resolved configuration (TOML), and in its [provenance] table
                            the machine and software stack the run ran on   (run_config)
    RUN/scenario.xml        the run's own copy of its scenario (MJCF; includes inlined)
    RUN/scenario.json       the scenario's name, source and the sha256 of the copy (JSON)
    RUN/arenas/NNNNNN.xml   the arena of episode N ([train] random_obstacles > 0)
                                                                            (run_scenario)
    RUN/episodes/NNNNNN.npz trajectories of episode N: training and greedy rollouts
                            (pose, MuJoCo qpos/qvel per control step, actions, the
                            agent's Q values at each decision, rewards)     (run_episodes)
    RUN/checkpoint.npz      agent state, random state, counters, metrics rows, config
                            (qoselm_mj.statefile: arrays + JSON, no pickle) (run_checkpoint)
    RUN/metrics.csv         one row per finished episode (CSV, rewritten whole, atomically)
    RUN/status.json         episodes done / planned, complete or not (JSON) (run_metrics)
    RUN/manifest.json       the run's records of what the project wrote into it: every
                            file's sha256 (train, render, report); readers refuse a file
                            the records do not name, and --force deletes only those
                                                                            (run_records)
    RUN/.lock               held (fcntl.flock, with the run directory itself) by the one
                            process writing the run; it names that process  (run_lock)

The names and the safe way to read a file are run_layout's.  `RunDir` is those parts
together, with what needs more than one of them: creating a run and --force, the lock's
start and end (a killed writer's leftovers removed, the last group settled), and the
cross-check of metrics, checkpoint and status.

Order of writes after each episode: trajectories, checkpoint, metrics, status.  Each is a
temporary file renamed into place, so after a kill (even -9) every file is whole, and the
checkpoint is the truth: resuming rewrites metrics.csv from it and redoes anything after.

Nothing read from a run directory can run code: no pickle (an old checkpoint.pkl is read
by statefile.read_plain_pickle, which interprets the pickle's opcodes itself and rebuilds
only plain data and arrays of plain dtypes; nothing is unpickled), every file is checked
(type, size, structure) and refused with a one-line RunError naming it, and links inside
a run are not followed.
"""

from __future__ import annotations

import contextlib

from ..config import ConfigError
from .run_checkpoint import CHECKPOINT_VERSION, RunCheckpoint
from .run_config import RunConfig
from .run_episodes import MAX_EPISODE_BYTES, OUTCOMES, RunEpisodes
from .run_layout import MANIFEST, MAX_TEXT_BYTES, RunError, RunLayout, one_line
from .run_lock import WriterLock
from .run_metrics import ALL_FIELDS, METRIC_FIELDS, RunMetrics, format_cell
from .run_records import MANIFEST_FORMAT, Records
from .run_scenario import RunScenario

__all__ = ["CHECKPOINT_VERSION", "MANIFEST", "MANIFEST_FORMAT", "MAX_EPISODE_BYTES",
           "MAX_TEXT_BYTES", "METRIC_FIELDS", "OUTCOMES", "RunDir", "RunError", "format_cell"]


class RunDir(RunLayout):
    """One run directory: its layout (RunLayout: names, safe reads) and its parts."""

    def __init__(self, path):
        super().__init__(path)
        self.manifest = Records(self)
        self.writer_lock = WriterLock(self)
        self.config = RunConfig(self, self.manifest)
        self.scenario = RunScenario(self, self.manifest)
        self.episodes = RunEpisodes(self, self.manifest)
        self.checkpoint = RunCheckpoint(self, self.manifest, self._explain_checkpoint)
        self.metrics = RunMetrics(self, self.manifest)

    # -- creation and --force ----------------------------------------------------------------

    def create(self, cfg: dict, force: bool = False) -> None:
        """Make a fresh run directory, or with force empty an existing run of every file
        the project wrote (anything else makes it refuse).  The caller holds lock()."""
        p = self.path
        if not self.lock_held():
            raise RuntimeError("RunDir.create needs the run's lock")
        if not self.is_empty():
            if not force:
                raise RunError(f"{p}: already exists (use --resume to continue it or --force "
                               f"to start over)")
            if not self.is_run():
                try:
                    self.config.read_saved()
                except RunError as e:
                    raise RunError(f"{p}: is not a run directory ({one_line(e)}); refusing "
                                   f"to delete it") from None
            self._delete_project_files()
        try:
            # config.toml first: a directory killed right here is still a (resumable) run.
            # (Its records are new: a run of the project's own records from here on.)
            self.config.write_new(cfg)
            self.folder(self.episodes_dir)
        except OSError as e:
            raise RunError(f"{p}: cannot create: {e.strerror or e}") from None

    def _delete_project_files(self) -> None:
        """--force: delete every file of the run, after checking that each is one its
        records name as it is (RunError listing the others; nothing deleted)."""
        foreign = self.manifest.foreign_files()
        if foreign:
            shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more"
                                              if len(foreign) > 5 else "")
            raise RunError(f"{self.path}: holds files a run does not write, or not as it "
                           f"wrote them ({shown}; {MANIFEST} names the run's); refusing to "
                           f"delete it (move them out, or train elsewhere)")
        for e in sorted(self.path.iterdir()):
            if e.name in (".lock", MANIFEST):
                continue
            if e.is_dir():
                for f in e.iterdir():
                    f.unlink()
                e.rmdir()
            else:
                e.unlink()
        self.manifest_path.unlink()  # last: a kill before it leaves the records standing
        self.manifest.forget()

    # -- the writer's lock ---------------------------------------------------------------------

    def lock_held(self) -> bool:
        return self.writer_lock.held()

    @contextlib.contextmanager
    def lock(self, command: str = "qoselm-mj"):
        """Hold the run's exclusive writer lock (RUN/.lock, fcntl.flock) for the block.

        A second process asking for it gets a RunError naming the holder's pid and
        command.  The lock dies with its process (also on kill -9).  Re-entrant within a
        process (demo trains, renders and reports under one lock).  Taking it removes a
        killed writer's leftovers; leaving it settles the records of the last group.
        """
        with self.writer_lock.hold(command) as taken:
            if not taken:
                yield self
                return
            try:
                self.check_folders()
                self.manifest.remove_stale_parts()
                yield self
                self.manifest.settle()
            finally:
                self.manifest.forget_landed()

    # -- the records of what the project wrote (run_records) ---------------------------------

    def records(self, fresh: bool = False) -> dict | None:
        return self.manifest.read(fresh)

    @contextlib.contextmanager
    def recording(self):
        """Hold the writes of the block (save_episode, save_checkpoint, write_metrics, ...)
        and land them together (one manifest.json write).  Nothing is written if the
        block raises."""
        with self.manifest.recording():
            yield self

    def put(self, path, data: bytes, suffix: str | None = None, sync: bool = True) -> None:
        """Write a file into the run, recorded (render and report write through this)."""
        self.manifest.put(path, data, suffix, sync)

    @contextlib.contextmanager
    def output(self, path):
        """For a writer that makes its file itself (a video encoder): yields a path in a
        temporary folder outside the run; what is made there is put into the run at
        `path` (recorded, atomically) when the block ends without an error."""
        import tempfile
        from pathlib import Path

        with tempfile.TemporaryDirectory(prefix="qoselm-mj-") as tmp:
            made = Path(tmp) / Path(path).name
            yield made
            self.put(path, made.read_bytes())

    def is_recorded(self, path) -> bool:
        return self.manifest.is_recorded(path)

    def is_empty(self) -> bool:
        return self.manifest.is_empty()

    def foreign_files(self) -> list[str]:
        return self.manifest.foreign_files()

    def remove_stale_parts(self) -> list[str]:
        return self.manifest.remove_stale_parts()

    def check_records(self, rows: list | None = None) -> None:
        """Cross-check the run's records against each other (RunError naming the file):
        metrics.csv's rows are the checkpoint's first rows, and status.json's count lies
        between (a writer killed after its checkpoint leaves them one episode behind:
        episodes done <= metrics rows <= checkpoint rows <= episodes done + 1)."""
        rows = self.read_metrics() if rows is None else rows
        state = self.load_checkpoint()
        if state is None:  # (the SB3 baseline's records have no checkpoint)
            return
        ck = state["rows"]
        done = self.status()["episodes_done"]
        where = self.checkpoint_file
        if not (len(rows) <= len(ck) <= done + 1):
            raise RunError(f"{where}: holds {len(ck)} episodes, {self.metrics_path.name} "
                           f"{len(rows)} and {self.status_path.name} {done}: not one run's "
                           f"records (another run's or an edited file)")
        for i, (a, b) in enumerate(zip(rows, ck)):
            k = next((k for k in ALL_FIELDS
                      if format_cell(a.get(k)) != format_cell(b.get(k))), None)
            if k is not None:
                raise RunError(f"{self.metrics_path}: episode {i + 1}: {k} = {a.get(k)!r}, "
                               f"the checkpoint's {b.get(k)!r}: not this run's metrics "
                               f"(another run's or an edited file)")

    # -- configuration (run_config) ----------------------------------------------------------

    def is_run(self) -> bool:
        return self.config.is_run()

    def load_config(self) -> dict:
        return self.config.load()

    def load_provenance(self) -> dict:
        return self.config.load_provenance()

    def note_provenance(self, key: str, value: str) -> None:
        self.config.note_provenance(key, value)

    # -- the scenario copy and arenas (run_scenario) ------------------------------------------

    def keep_scenario(self, source, read_from=None):
        return self.scenario.keep(source, read_from)

    def scenario_info(self) -> dict | None:
        return self.scenario.info()

    def load_scenario(self, fallback=None):
        return self.scenario.load(fallback)

    def record_arena(self, episode: int, text: str) -> None:
        self.scenario.record_arena(episode, text)

    def arena_digest(self, episode: int) -> str | None:
        return self.scenario.arena_digest(episode)

    def load_arena(self, episode: int):
        return self.scenario.load_arena(episode)

    # -- per-episode trajectories (run_episodes) ----------------------------------------------

    def save_episode(self, episode: int, rollouts: dict) -> None:
        self.episodes.save(episode, rollouts)

    def load_episode(self, episode: int) -> dict:
        return self.episodes.load(episode)

    def stored_episodes(self) -> list[int]:
        return self.episodes.stored()

    def damaged_episodes(self, upto: int) -> list[int]:
        return self.episodes.damaged(upto)

    # -- checkpoint (run_checkpoint) ----------------------------------------------------------

    def save_checkpoint(self, state: dict) -> None:
        self.checkpoint.save(state)

    def load_checkpoint(self) -> dict | None:
        """Checked for structure here; whether it fits the run: build.check_checkpoint
        and build.restore_agent."""
        return self.checkpoint.load()

    def _explain_checkpoint(self, state: dict) -> None:
        """A checkpoint its records do not name: raise the reason it does not fit the
        run, where the run's own checks find one (build.check_checkpoint, restore_agent:
        another algorithm, other settings, unfit weights); else return."""
        from . import build

        with contextlib.suppress(ConfigError):
            cfg = self.load_config()
            if cfg.get("algo") == "dqn":
                return
            build.check_checkpoint(self, cfg, state)
            build.restore_agent(cfg, state, self.checkpoint_file)
            build.check_progress(self, state)

    # -- metrics and status (run_metrics) -----------------------------------------------------

    def write_metrics(self, rows: list[dict], sync: bool = True) -> None:
        self.metrics.write(rows, sync)

    def read_metrics(self) -> list[dict]:
        return self.metrics.read()

    def write_status(self, done: int, planned: int, sync: bool = True) -> None:
        self.metrics.write_status(done, planned, sync)

    def status(self) -> dict:
        return self.metrics.status()
