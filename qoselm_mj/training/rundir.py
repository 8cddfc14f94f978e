"""The run directory: what a training run leaves behind, written so a kill never corrupts it.

    RUN/config.toml         the resolved configuration (TOML), and in its [provenance] table
                            the machine and software stack the run ran on
    RUN/scenario.xml        the run's own copy of its scenario (MJCF; includes inlined)
    RUN/scenario.json       the scenario's name, source and the sha256 of the copy (JSON)
    RUN/metrics.csv         one row per finished episode (CSV, rewritten whole, atomically)
    RUN/episodes/NNNNNN.npz trajectories of episode N: training and greedy rollouts
                            (pose, MuJoCo qpos/qvel per control step, actions, the
                            agent's Q values at each decision, rewards)
    RUN/arenas/NNNNNN.xml   the arena of episode N ([train] random_obstacles > 0)
    RUN/checkpoint.npz      agent state, random state, counters, metrics rows, config
                            (qoselm_mj.statefile: arrays + JSON, no pickle)
    RUN/status.json         episodes done / planned, complete or not (JSON)
    RUN/manifest.json       the run's records of what the project wrote into it: every
                            file's sha256 (train, render, report); readers refuse a file
                            the records do not name, and --force deletes only those
    RUN/.lock               held (fcntl.flock, with the run directory itself) by the one
                            process writing the run; it names that process

Order of writes after each episode: trajectories, checkpoint, metrics, status.  Each is a
temporary file renamed into place, so after a kill (even -9) every file is whole, and the
checkpoint is the truth: resuming rewrites metrics.csv from it and redoes anything after.

Every write into the run names the file and its new sha256 in manifest.json first (beside
the old one: after a kill either is the run's), then writes it; a group (an episode's
files) is one manifest write.  So a file the run did not write (another run's, an edited
one, a user's file with a look-alike name) is told apart from the run's own, and --force
deletes only what the records name.  Runs made before manifest.json are read as before.

Nothing read from a run directory can run code: no pickle (an old checkpoint.pkl is read
by statefile.read_plain_pickle, which interprets the pickle's opcodes itself and rebuilds
only plain data and arrays of plain dtypes; nothing is unpickled), every file is checked (type, size, structure) and refused with a one-line
RunError naming it, and links inside a run are not followed.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import os
import re
from pathlib import Path

import numpy as np

from ..config import PROVENANCE_TABLE, ConfigError, read_toml, to_toml
from ..errors import QoselmError
from ..fileio import atomic_path, write_bytes, write_text

METRIC_FIELDS = (
    "episode", "steps", "return", "success", "collision", "timeout", "path_length",
    "shortest_length", "path_error", "greedy_steps", "greedy_return", "greedy_success",
    "greedy_collision", "greedy_path_length", "greedy_path_error", "epsilon", "td_error",
    "fit_r2", "wall_s",
)
CHECKPOINT_VERSION = 2
MAX_TEXT_BYTES = 256 * 2**20  # metrics.csv, config.toml, status.json, scenario.json
MAX_EPISODE_BYTES = 2**30
OUTCOMES = ("success", "collision", "timeout")

# Exact names of what the project writes into a run (--force deletes these and only these).
_TOP_FILES = {"config.toml", "metrics.csv", "checkpoint.npz", "checkpoint.pkl", "status.json",
              "scenario.xml", "scenario.json", "report.html", ".lock", "manifest.json"}
MANIFEST = "manifest.json"
MANIFEST_FORMAT = "qoselm-mj run records"
_SHA = re.compile(r"[0-9a-f]{64}")
# The videos `render` writes (report embeds the MP4 ones).
VIDEO_NAME = re.compile(r"video_(first|last|best|greedy|\d+)(_(greedy|train))?\.(mp4|gif)")
_TOP_PATTERNS = (
    VIDEO_NAME,
    re.compile(r"paths(_(greedy|train))?\.png"),
)
_SUBDIRS = {"episodes": re.compile(r"\d{6,}\.npz"), "arenas": re.compile(r"\d{6,}\.xml")}
# atomic_path's temporary files: ".<name>.<8 random characters>.part<suffix>"
_PART = re.compile(r"\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.part(\.[a-z0-9]+)?")


class RunError(QoselmError, ValueError):
    """A run directory problem (one-line message)."""


def _one_line(e) -> str:
    return " ".join(str(e).split())


def _safe_rel(rel: str) -> bool:
    """A name the records may hold: a file in the run, or in its episodes/ or arenas/."""
    parts = rel.split("/")
    if any(x in ("", ".", "..") for x in parts):
        return False
    return len(parts) == 1 or (len(parts) == 2 and parts[0] in _SUBDIRS)


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _write_or_delete(p: Path, data: bytes | None, suffix: str | None,
                     sync: bool = True) -> None:
    if data is None:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    else:
        write_bytes(p, data, suffix=suffix, sync=sync)


class RunDir:
    def __init__(self, path):
        self.path = Path(path)
        self._records = None  # manifest.json as last read or written (a dict), or None
        self._batch = None  # the writes held by recording()

    # -- layout ------------------------------------------------------------------------------

    @property
    def config_path(self):
        return self.path / "config.toml"

    @property
    def metrics_path(self):
        return self.path / "metrics.csv"

    @property
    def checkpoint_path(self):
        return self.path / "checkpoint.npz"

    @property
    def legacy_checkpoint_path(self):
        return self.path / "checkpoint.pkl"

    @property
    def checkpoint_file(self) -> Path:
        """The checkpoint a reader takes: checkpoint.npz, else an old checkpoint.pkl."""
        p = self.checkpoint_path
        if p.exists() or p.is_symlink() or not (self.legacy_checkpoint_path.exists()
                                                or self.legacy_checkpoint_path.is_symlink()):
            return p
        return self.legacy_checkpoint_path

    @property
    def status_path(self):
        return self.path / "status.json"

    @property
    def scenario_path(self):
        return self.path / "scenario.xml"

    @property
    def scenario_info_path(self):
        return self.path / "scenario.json"

    @property
    def lock_path(self):
        return self.path / ".lock"

    @property
    def episodes_dir(self):
        return self.path / "episodes"

    @property
    def arenas_dir(self):
        return self.path / "arenas"

    @property
    def manifest_path(self):
        return self.path / MANIFEST

    def episode_path(self, episode: int) -> Path:
        return self.episodes_dir / f"{episode:06d}.npz"

    def arena_path(self, episode: int) -> Path:
        return self.arenas_dir / f"{episode:06d}.xml"

    def _is_project_name(self, name: str, sub: str | None = None) -> bool:
        """Is `name` (in RUN, or in RUN/<sub>) a file the project writes?"""
        m = _PART.fullmatch(name)
        if m:  # a temporary file of one of our names
            name = m.group("name")
        if sub is not None:
            return bool(_SUBDIRS[sub].fullmatch(name))
        if name in _TOP_FILES or any(p.fullmatch(name) for p in _TOP_PATTERNS):
            return True
        # report.py writes a video too large to embed beside the page: report_<run>.mp4
        return bool(re.fullmatch(r"report_" + re.escape(self.path.resolve().name)
                                 + r"(_\d+)?\.mp4", name))

    def is_empty(self) -> bool:
        """Not there, or a directory holding nothing but a writer's lock file, its records
        and the temporary files of a writer killed before its first file landed (a run
        killed while writing config.toml is started afresh, not "not a run directory").
        A temporary file counts as a writer's only where the records name its file as
        being written (a user's `.config.toml.mybackup.part` makes a folder not empty)."""
        import stat

        if not self.path.is_dir():
            return True
        try:
            doc = self.records(fresh=True)
        except RunError:
            return False
        for e in self.path.iterdir():
            if e.name == ".lock" or (e.name == MANIFEST and doc is not None):
                continue
            m = _PART.fullmatch(e.name)
            try:
                st = os.lstat(e)
            except OSError:
                return False
            if not (m and stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
                    and self._writers_part(m.group("name"), doc)):
                return False
        return True

    @staticmethod
    def _writers_part(rel: str, doc: dict | None) -> bool:
        """Is a temporary file of `rel` one a writer of the run left (killed)?  Those of
        manifest.json (the records' own), and of the files the records name as being
        written when the writer stopped."""
        return rel == MANIFEST or (doc is not None and rel in doc["writing"])

    def is_run(self) -> bool:
        """A directory whose config.toml is a run configuration (not any config.toml)."""
        try:
            cfg = self._read_config()
        except (RunError, ConfigError):
            return False
        return isinstance(cfg, dict)

    # -- the records of what the project wrote (manifest.json) --------------------------------

    _landed: dict = {}  # (realpath of a run, pid) -> {name: sha256} this process wrote

    def _rel(self, p) -> str:
        """`p` (a file in the run) as the records name it: relative, with '/'."""
        p = Path(p)
        try:
            rel = p.relative_to(self.path)
        except ValueError:
            rel = Path(os.path.realpath(p.parent), p.name).relative_to(
                os.path.realpath(self.path))
        return rel.as_posix()

    def records(self, fresh: bool = False) -> dict | None:
        """manifest.json, checked: {"files": {name: [sha256, ...]}, "writing": [name, ...]}
        (None for a run made before runs kept records).  A name has two digests while its
        file is being written (the old and the new content: after a kill either is the
        run's); "writing" names the files of the last group written."""
        if self._records is not None and not fresh:
            return self._records
        p = self.manifest_path
        if not p.exists() and not p.is_symlink():
            self._records = None
            return None
        text = self._read_text(p, "record of the run's files", 64 * 2**20)
        try:
            doc = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise RunError(f"{p}: damaged: not valid JSON ({_one_line(e)[:80]})") from None
        files = doc.get("files") if isinstance(doc, dict) else None
        writing = doc.get("writing") if isinstance(doc, dict) else None
        ok = (isinstance(files, dict) and isinstance(writing, list)
              and doc.get("format") == MANIFEST_FORMAT and doc.get("version") == 1
              and all(isinstance(k, str) and _safe_rel(k) and isinstance(v, list) and v
                      and all(isinstance(d, str) and _SHA.fullmatch(d) for d in v)
                      for k, v in files.items())
              and all(isinstance(w, str) and w in files for w in writing))
        if not ok:
            raise RunError(f"{p}: damaged: not a run's records (format {MANIFEST_FORMAT!r}, "
                           f"version 1, files: name -> sha256 list, writing)")
        self._records = doc
        return doc

    def _write_records(self, doc: dict) -> None:
        write_text(self.manifest_path, json.dumps(doc, separators=(",", ":")) + "\n")
        self._records = doc

    def _digest_on_disk(self, rel: str) -> str | None:
        """sha256 of RUN/<rel> if it is a regular file (None if not there or not one)."""
        import stat

        p = self.path / rel
        try:
            if not stat.S_ISREG(os.lstat(p).st_mode):
                return None
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        except OSError:
            return None
        return h.hexdigest()

    def _settle(self, doc: dict) -> bool:
        """Reduce the names of the last group written to the content that landed (known
        to this process, else hashed on disk); True if the records changed."""
        if not doc["writing"]:
            return False
        landed = RunDir._landed.get(self._lock_key(), {})
        for rel in doc["writing"]:
            have = doc["files"][rel]
            d = landed.get(rel)
            if d not in have:
                d = self._digest_on_disk(rel)
            if d in have:
                doc["files"][rel] = [d]
            elif d is None and len(have) == 1:  # a new file that never landed
                del doc["files"][rel]
            # else: a file the records do not name as it is: left for readers to refuse
        doc["writing"] = []
        return True

    @contextlib.contextmanager
    def recording(self):
        """Hold the writes of the block (save_episode, save_checkpoint, write_metrics, ...)
        and land them together: one manifest.json write naming each file's old and new
        sha256, then the files in order.  Nothing is written if the block raises."""
        if self._batch is not None:
            yield self
            return
        self._batch = []
        try:
            yield self
            batch = self._batch
        finally:
            self._batch = None
        self._land(batch)

    def put(self, path, data: bytes, suffix: str | None = None, sync: bool = True) -> None:
        """Write `data` to `path` (a file in the run) atomically, recorded in manifest.json
        (render and report write their outputs into a run through this).  sync=False:
        renamed into place without an fsync (fileio.write_bytes), for the files a
        --resume rebuilds from the checkpoint."""
        if self._batch is not None:
            self._batch.append((Path(path), data, suffix, sync))
        else:
            self._land([(Path(path), data, suffix, sync)])

    @contextlib.contextmanager
    def output(self, path):
        """For a writer that makes its file itself (a video encoder): yields a path in a
        temporary folder outside the run; what is made there is put into the run at
        `path` (recorded, atomically) when the block ends without an error."""
        import tempfile

        with tempfile.TemporaryDirectory(prefix="qoselm-mj-") as tmp:
            made = Path(tmp) / Path(path).name
            yield made
            self.put(path, made.read_bytes())

    def is_recorded(self, path) -> bool:
        """Is `path` (a file in the run) one its records name as it is?  A file that is
        not there counts as recorded (nothing of anyone's to lose); so does any file of
        a run made before the records (written by name, as then)."""
        p = Path(path)
        if not p.exists() and not p.is_symlink():
            return True
        doc = self.records(fresh=True)
        if doc is None:
            return True
        want = doc["files"].get(self._rel(p))
        return bool(want) and self._digest_on_disk(self._rel(p)) in want

    def _land(self, batch: list, new: bool = False) -> None:
        if not batch:
            return
        doc = None if new else self.records(fresh=True)
        if doc is None and not new:  # a run made before runs kept records: as then
            for p, data, suffix, sync in batch:
                _write_or_delete(p, data, suffix, sync)
            return
        if doc is None:
            doc = {"format": MANIFEST_FORMAT, "version": 1, "files": {}, "writing": []}
        self._settle(doc)
        digests = []
        for p, data, _, _ in batch:
            rel = self._rel(p)
            if not _safe_rel(rel) or rel in (MANIFEST, ".lock"):
                raise RuntimeError(f"internal error: {p} is not a file a run records")
            if data is None:  # deleted after the group lands (an old checkpoint.pkl)
                digests.append((rel, None))
                continue
            d = _sha(data)
            have = doc["files"].get(rel, [])
            doc["files"][rel] = have + ([d] if d not in have else [])
            digests.append((rel, d))
            if rel not in doc["writing"]:
                doc["writing"].append(rel)
        self._write_records(doc)
        self._records = doc
        landed = RunDir._landed.setdefault(self._lock_key(), {})
        for (p, data, suffix, sync), (rel, d) in zip(batch, digests):
            landed.pop(rel, None)
            _write_or_delete(p, data, suffix, sync)
            if d is not None:
                landed[rel] = d

    def _verify(self, p: Path, data: bytes | None = None) -> None:
        """Refuse a file the run's records do not name as it is: another run's, a copied
        or an edited one (after the per-file checks, which say what is damaged).  A run
        without records (made before them) is not checked here."""
        rel = self._rel(p)
        got = _sha(data) if data is not None else self._digest_on_disk(rel)
        want = None
        for fresh in (False, True):  # a writer may have landed a group since the last read
            doc = self.records(fresh=fresh)
            if doc is None:
                return
            want = doc["files"].get(rel)
            if want and got in want:
                return
        if not want:
            raise RunError(f"{p}: not a file this run wrote ({MANIFEST} does not name it): "
                           f"another run's or a copied file is not shown as this run's")
        raise RunError(f"{p}: not the file this run wrote (sha256 {str(got)[:12]}..., its "
                       f"{MANIFEST} records {want[-1][:12]}...): another run's or an edited "
                       f"file; the run's files are not to be edited")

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
            if any(format_cell(a.get(k)) != format_cell(b.get(k)) for k in METRIC_FIELDS):
                k = next(k for k in METRIC_FIELDS
                         if format_cell(a.get(k)) != format_cell(b.get(k)))
                raise RunError(f"{self.metrics_path}: episode {i + 1}: {k} = {a.get(k)!r}, "
                               f"the checkpoint's {b.get(k)!r}: not this run's metrics "
                               f"(another run's or an edited file)")

    # -- reading files safely ------------------------------------------------------------------

    def check_folders(self) -> None:
        """Raise RunError if a folder of the run (episodes/, arenas/) is a symbolic link or
        not a folder: nothing is read or written through a link inside a run (lstat)."""
        import stat

        for d in (self.episodes_dir, self.arenas_dir):
            try:
                mode = os.lstat(d).st_mode
            except FileNotFoundError:
                continue
            except OSError as e:
                raise RunError(f"{d}: cannot read: {e.strerror or e}") from None
            if stat.S_ISLNK(mode):
                raise RunError(f"{d}: is a symbolic link; a run's folders are its own "
                               f"(nothing is read or written through a link in a run)")
            if not stat.S_ISDIR(mode):
                raise RunError(f"{d}: not a folder")

    def _folder(self, d: Path) -> Path:
        """Make a folder of the run (episodes/, arenas/) if it is not there; refuse a link."""
        try:
            d.mkdir(exist_ok=True)
        except FileExistsError:
            pass
        except OSError as e:
            raise RunError(f"{d}: cannot create: {e.strerror or e}") from None
        self.check_folders()
        return d

    def _regular(self, p: Path, what: str, max_bytes: int) -> int:
        """Raise RunError unless p is a regular file (not a link) of at most max_bytes."""
        if p.parent != self.path:
            self.check_folders()
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            raise RunError(f"{p}: no {what}") from None
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        import stat

        if stat.S_ISLNK(st.st_mode):
            raise RunError(f"{p}: is a symbolic link; a run directory's files are read only "
                           f"as regular files")
        if not stat.S_ISREG(st.st_mode):
            raise RunError(f"{p}: not a regular file")
        if st.st_size > max_bytes:
            raise RunError(f"{p}: {st.st_size / 1e6:.0f} MB, more than a {what} can be")
        return st.st_size

    def _read_text(self, p: Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
        self._regular(p, what, max_bytes)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise RunError(f"{p}: damaged {what}: not UTF-8 text (byte {e.start})") from None

    def _read_config(self) -> dict:
        """config.toml, checked to be a run configuration (RunError naming the problem)."""
        from ..config import ALGOS

        p = self.config_path
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{self.path}: not a run directory (no config.toml)")
        self._regular(p, "config file", 16 * 2**20)
        try:
            cfg = read_toml(p)
        except ConfigError as e:
            raise RunError(_one_line(e)) from None
        # "dqn": the SB3 baseline's runs (dqn.run_dqn), for render and report.
        if cfg.get("algo") not in ALGOS + ("dqn",) or not all(isinstance(cfg.get(k), dict)
                                                   for k in ("env", "agent", "train")):
            raise RunError(f"{p}: not a run configuration (needs algo = one of "
                           f"{', '.join(ALGOS + ('dqn',))} and tables [env], [agent], [train])")
        return cfg

    # -- creation ------------------------------------------------------------------------------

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
                    self._read_config()
                except RunError as e:
                    raise RunError(f"{p}: is not a run directory ({_one_line(e)}); refusing "
                                   f"to delete it") from None
            self._delete_project_files()
        try:
            # config.toml first: a directory killed right here is still a (resumable) run.
            # (Its records are new: a run of the project's own records from here on.)
            text = to_toml({**cfg, PROVENANCE_TABLE: _provenance()})
            self._land([(self.config_path, text.encode("utf-8"), None, True)], new=True)
            self._folder(self.episodes_dir)
        except OSError as e:
            raise RunError(f"{p}: cannot create: {e.strerror or e}") from None

    def recorded_episodes(self) -> int:
        """How many episodes the run's own records say it wrote (the most of status.json,
        metrics.csv and the checkpoint; each read if it can be), plus the one a killed
        writer may have stored before its checkpoint."""
        n = 0
        with contextlib.suppress(RunError, ConfigError, OSError, ValueError):
            n = max(n, self.status()["episodes_done"])
        with contextlib.suppress(RunError, ConfigError, OSError, ValueError):
            n = max(n, len(self.read_metrics()))
        with contextlib.suppress(RunError, ConfigError, OSError, ValueError):
            st = self.load_checkpoint()
            n = max(n, len(st["rows"]) if st else 0)
        return n + 1

    def _recorded(self, sub: str, name: str, upto: int, arenas: dict) -> bool:
        """Is RUN/<sub>/<name> one the run's records say it wrote?"""
        m = _PART.fullmatch(name)
        base = m.group("name") if m else name
        if not re.fullmatch(r"\d{6}\." + ("npz" if sub == "episodes" else "xml"), base):
            return False
        if sub == "arenas" and not m and base not in arenas:
            return False
        return 1 <= int(base[:6]) <= upto

    def foreign_files(self) -> list[str]:
        """Paths (relative to the run) of everything the project did not write: what its
        records (manifest.json) do not name as it is.  A run made before the records: in
        episodes/ and arenas/ only the files of the episodes its records name, elsewhere
        the project's file names."""
        import stat

        doc = self.records(fresh=True)
        if doc is not None:
            return self._unrecorded(doc)
        foreign = []
        upto = None
        for e in sorted(self.path.iterdir()):
            st = os.lstat(e)
            if e.name in _SUBDIRS and stat.S_ISDIR(st.st_mode):
                if upto is None:
                    upto = self.recorded_episodes()
                    arenas = {}
                    with contextlib.suppress(RunError, OSError, ValueError):
                        arenas = (self.scenario_info() or {}).get("arenas", {})
                for f in sorted(e.iterdir()):
                    if not (os.path.isfile(f) and not os.path.islink(f)
                            and self._is_project_name(f.name, e.name)
                            and self._recorded(e.name, f.name, upto, arenas)):
                        foreign.append(f"{e.name}/{f.name}")
            elif not (stat.S_ISREG(st.st_mode) and self._is_project_name(e.name)):
                foreign.append(e.name)
        return foreign

    def _unrecorded(self, doc: dict) -> list[str]:
        """What is in the run but not in its records as it is (foreign_files)."""
        import stat

        def ours(rel: str, e: Path) -> bool:
            try:
                st = os.lstat(e)
            except OSError:
                return False
            if not stat.S_ISREG(st.st_mode):
                return False
            m = _PART.fullmatch(e.name)
            if m:  # a killed writer's temporary file (of a file it was writing)
                base = rel[:len(rel) - len(e.name)] + m.group("name")
                return st.st_uid == os.getuid() and self._writers_part(base, doc)
            if rel in (".lock", MANIFEST):
                return True
            want = doc["files"].get(rel)
            return bool(want) and self._digest_on_disk(rel) in want

        foreign = []
        for e in sorted(self.path.iterdir()):
            if e.name in _SUBDIRS and e.is_dir() and not e.is_symlink():
                foreign += [f"{e.name}/{f.name}" for f in sorted(e.iterdir())
                            if not ours(f"{e.name}/{f.name}", f)]
            elif not ours(e.name, e):
                foreign.append(e.name)
        return foreign

    def _delete_project_files(self) -> None:
        if self.records(fresh=True) is None:
            raise RunError(f"{self.path}: made before runs kept records of their files "
                           f"({MANIFEST}), so --force cannot tell the run's files from yours; "
                           f"refusing to delete it (delete or move it yourself)")
        foreign = self.foreign_files()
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
        self._records = None

    def remove_stale_parts(self) -> list[str]:
        """After a killed writer (lock held): delete its temporary files, those of the
        files its records name as being written (and of manifest.json), owned by this
        user, and settle the records to what landed.  Any other file named like ours
        stays (a user's `.config.toml.mybackup.part`); so does everything in a run made
        before the records."""
        import stat

        RunDir._landed.pop(self._lock_key(), None)  # a new writer: the disk is the truth
        doc = self.records(fresh=True)
        removed = []
        for d, sub in ((self.path, None), (self.episodes_dir, "episodes"),
                       (self.arenas_dir, "arenas")):
            if not d.is_dir() or d.is_symlink():
                continue
            for f in d.iterdir():
                m = _PART.fullmatch(f.name)
                if not m or not self._writers_part((sub + "/" if sub else "")
                                                   + m.group("name"), doc):
                    continue
                with contextlib.suppress(OSError):
                    st = os.lstat(f)
                    if stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid():
                        f.unlink()
                        removed.append(str(f.relative_to(self.path)))
        if doc is not None and self._settle(doc):
            self._write_records(doc)
        return removed

    # -- the writer's lock ---------------------------------------------------------------------

    _held: dict = {}  # (realpath of a run, pid) -> [fd, depth]: this process's locks

    def _lock_key(self) -> tuple:
        return os.path.realpath(self.path), os.getpid()  # a forked child holds nothing

    def lock_held(self) -> bool:
        return self._lock_key() in RunDir._held

    @contextlib.contextmanager
    def lock(self, command: str = "qoselm-mj"):
        """Hold the run's exclusive writer lock (RUN/.lock, fcntl.flock) for the block.

        A second process asking for it gets a RunError naming the holder's pid and
        command.  The lock dies with its process (also on kill -9).  Re-entrant within a
        process (demo trains, renders and reports under one lock).
        """
        import fcntl

        key = self._lock_key()
        if key in RunDir._held:
            RunDir._held[key][1] += 1
            try:
                yield self
            finally:
                RunDir._held[key][1] -= 1
            return
        try:  # the lock is on the directory itself: `rm RUN/.lock` cannot take it away
            dfd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as e:
            raise RunError(f"{self.path}: cannot take the run's lock: "
                           f"{e.strerror or e}") from None
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                         0o644)
        except OSError as e:
            os.close(dfd)
            what = "is a symbolic link" if e.errno == errno.ELOOP else (e.strerror or str(e))
            raise RunError(f"{self.path}: cannot take the run's lock {self.lock_path.name}: "
                           f"{what}") from None
        try:
            try:
                fcntl.flock(dfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
                pid, _, cmd = holder.partition(" ")
                who = f"pid {pid}" + (f", {cmd}" if cmd else "") if pid else "another process"
                raise RunError(f"{self.path}: being written by another process ({who}); "
                               f"one run directory is written by one process at a time") \
                    from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {command}\n".encode(), 0)
            RunDir._held[key] = [fd, 1]
            try:
                self.check_folders()
                self.remove_stale_parts()
                yield self
                with contextlib.suppress(OSError, RunError):  # the last group landed
                    doc = self.records(fresh=True)
                    if doc is not None and self._settle(doc):
                        self._write_records(doc)
            finally:
                del RunDir._held[key]
                RunDir._landed.pop(key, None)
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # releases the flocks
            os.close(dfd)

    # -- configuration ------------------------------------------------------------------------

    def load_provenance(self) -> dict:
        """The machine and stack recorded at creation ({} for runs made before it was)."""
        doc = self._read_config()
        self._verify(self.config_path)
        p = doc.get(PROVENANCE_TABLE)
        return dict(p) if isinstance(p, dict) else {}

    def note_provenance(self, key: str, value: str) -> None:
        """Add one line to the [provenance] record (e.g. a resume on another stack)."""
        doc = self._read_config()
        self._verify(self.config_path)
        prov = doc.setdefault(PROVENANCE_TABLE, {})
        if isinstance(prov, dict):
            prov[key] = str(value)
            self.put(self.config_path, to_toml(doc).encode("utf-8"))

    def load_config(self) -> dict:
        """The run's configuration (without the [provenance] record), completed with
        today's defaults and validated."""
        from ..config import merge, resolve, validate

        if not self.path.is_dir():
            raise RunError(f"{self.path}: no such run directory")
        saved = self._read_config()
        saved.pop(PROVENANCE_TABLE, None)
        if saved["algo"] == "dqn":  # the SB3 baseline's record (dqn.run_dqn): as written
            if self.checkpoint_path.exists() or self.checkpoint_path.is_symlink():
                raise RunError(f"{self.config_path}: says algo dqn, but the run holds a "
                               f"checkpoint (DQN records have none): not a consistent run")
            self._verify(self.config_path)
            return saved
        try:
            cfg = merge(resolve(saved["algo"]), {k: v for k, v in saved.items() if k != "algo"},
                        str(self.config_path))
            validate(cfg)
        except ConfigError as e:
            msg = _one_line(e)
            if not msg.startswith(str(self.config_path)):
                msg = f"{self.config_path}: {msg}"
            raise RunError(msg) from None
        self._verify(self.config_path)
        return cfg

    # -- the scenario copy ----------------------------------------------------------------------

    def keep_scenario(self, source, read_from=None):
        """Copy the scenario `source` (a shipped name or a file) into the run, with its
        sha256; return the copy, loaded.  The copy must load to the same arena.
        read_from: where to read it (a worker's copy of `source`, which is what is
        recorded)."""
        from ..world.scenario import ScenarioError, load_scenario, self_contained_text

        reads = source if read_from is None else read_from
        original = load_scenario(reads)
        data = self_contained_text(reads)
        name = original.name
        try:
            info = {"name": name, "source": str(source),
                    "source_sha256": hashlib.sha256(original.path.read_bytes()).hexdigest(),
                    "sha256": hashlib.sha256(data).hexdigest(), "arenas": {}}
            with self.recording():
                self.put(self.scenario_path, data)
                self.put(self.scenario_info_path,
                         (json.dumps(info, indent=2) + "\n").encode("utf-8"))
        except OSError as e:
            raise RunError(f"{self.path}: cannot keep a copy of the scenario: "
                           f"{e.strerror or e}") from None
        try:
            copy = load_scenario(self.scenario_path, name=name)
        except ScenarioError as e:
            raise RunError(f"{source}: cannot keep a self-contained copy in the run: "
                           f"{_one_line(e)}") from None
        if (copy.boxes, copy.bounds, copy.start, copy.goal, copy.goal_radius) != \
                (original.boxes, original.bounds, original.start, original.goal,
                 original.goal_radius):
            raise RunError(f"{source}: its self-contained copy loads to another arena; "
                           f"inline its <include>s by hand")
        return copy

    def scenario_info(self) -> dict | None:
        """scenario.json (None for a run made before runs kept their scenario)."""
        p = self.scenario_info_path
        if not p.exists() and not p.is_symlink():
            return None
        text = self._read_text(p, "scenario record", 16 * 2**20)
        try:
            info = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise RunError(f"{p}: damaged: not valid JSON ({_one_line(e)[:80]})") from None
        ok = (isinstance(info, dict) and isinstance(info.get("name"), str)
              and isinstance(info.get("sha256"), str) and isinstance(info.get("arenas", {}), dict)
              and all(isinstance(k, str) and isinstance(v, str)
                      for k, v in info.get("arenas", {}).items()))
        if not ok:
            raise RunError(f"{p}: damaged: expected name, sha256 and arenas")
        self._verify(p, text.encode("utf-8"))
        return info

    def load_scenario(self, fallback=None):
        """The run's copy of its scenario, after checking its sha256.  A run from before
        runs kept their scenario loads `fallback` (its config's scenario) instead."""
        from ..world.scenario import ScenarioError, load_scenario

        info = self.scenario_info()
        if info is None:
            if fallback is None:
                raise RunError(f"{self.path}: no scenario.xml")
            return load_scenario(fallback)
        self._check_digest(self.scenario_path, info["sha256"], "scenario copy")
        try:
            return load_scenario(self.scenario_path, name=info["name"])
        except ScenarioError as e:
            raise RunError(f"{self.scenario_path}: the run's scenario copy is unusable: "
                           f"{_one_line(e)}") from None

    def _check_digest(self, p: Path, want: str, what: str) -> None:
        self._regular(p, what, 64 * 2**20)
        try:
            got = hashlib.sha256(p.read_bytes()).hexdigest()
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        if got != want:
            raise RunError(f"{p}: changed since the run wrote it (sha256 {got[:12]}..., "
                           f"recorded {want[:12]}...); the run's files are not to be edited")

    def record_arena(self, episode: int, text: str) -> None:
        """Write RUN/arenas/NNNNNN.xml and record its sha256 in scenario.json."""
        p = self.arena_path(episode)
        self._folder(self.arenas_dir)
        info = self.scenario_info() or {"name": None, "sha256": "", "arenas": {}}
        info.setdefault("arenas", {})[p.name] = hashlib.sha256(text.encode()).hexdigest()
        with self.recording():
            self.put(p, text.encode("utf-8"))
            self.put(self.scenario_info_path,
                     (json.dumps(info, indent=2) + "\n").encode("utf-8"))

    def arena_digest(self, episode: int) -> str | None:
        info = self.scenario_info()
        return None if info is None else info.get("arenas", {}).get(f"{episode:06d}.xml")

    def load_arena(self, episode: int):
        """The arena of a random-arena run's episode (checked against its sha256)."""
        from ..world.scenario import ScenarioError, load_scenario

        p = self.arena_path(episode)
        want = self.arena_digest(episode)
        if want is not None:
            self._check_digest(p, want, "arena")
        else:
            self._regular(p, "arena", 64 * 2**20)
        try:
            return load_scenario(p)
        except ScenarioError as e:
            raise RunError(f"{p}: unusable arena: {_one_line(e)}") from None

    # -- per-episode outputs -----------------------------------------------------------------------

    def save_episode(self, episode: int, rollouts: dict) -> None:
        """rollouts: {'train': Rollout, 'greedy': Rollout or None}."""
        arrays = {}
        for kind, r in rollouts.items():
            if r is None:
                continue
            for k, v in r.arrays().items():
                arrays[f"{kind}_{k}"] = v
        self._folder(self.episodes_dir)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        self.put(self.episode_path(episode), buf.getvalue(), suffix=".npz")

    def load_episode(self, episode: int) -> dict:
        """The arrays of a stored episode, checked (RunError naming the file if damaged)."""
        from ..statefile import StateFileError, read_arrays

        p = self.episode_path(episode)
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{self.path}: no trajectory for episode {episode}")
        self._regular(p, "trajectory file", MAX_EPISODE_BYTES)
        try:
            z = read_arrays(p, max_bytes=4 * MAX_EPISODE_BYTES)
        except StateFileError as e:
            raise RunError(f"{_one_line(e)} (a damaged trajectory; --resume rewrites it)") \
                from None
        problem = _episode_problem(z)
        if problem:
            raise RunError(f"{p}: damaged trajectory: {problem}")
        self._verify(p)
        return z

    def stored_episodes(self) -> list[int]:
        """The episodes with a stored file (names the project writes: NNNNNN.npz; a killed
        writer's leftover .part file is not one)."""
        self.check_folders()
        d = self.episodes_dir
        if not d.is_dir():
            return []
        return sorted(int(p.name[:-4]) for p in d.iterdir()
                      if _SUBDIRS["episodes"].fullmatch(p.name))

    def damaged_episodes(self, upto: int) -> list[int]:
        """Stored episodes 1..upto whose file exists but cannot be read back whole."""
        bad = []
        for n in range(1, upto + 1):
            p = self.episode_path(n)
            if p.exists() or p.is_symlink():
                try:
                    self.load_episode(n)
                except RunError:
                    bad.append(n)
        return bad

    # -- checkpoint ---------------------------------------------------------------------------

    def save_checkpoint(self, state: dict) -> None:
        from ..statefile import StateFileError, encode

        state = dict(state, version=CHECKPOINT_VERSION)
        state["rows"] = [{k: _plain(v) for k, v in row.items()} for row in state["rows"]]
        try:
            data = encode(state)
        except StateFileError as e:
            raise RuntimeError(f"internal error: checkpoint not storable: {e}") from None
        self.put(self.checkpoint_path, data, suffix=".npz")
        if self.legacy_checkpoint_path.is_file():  # an old pickle, outdated once it lands
            self.put(self.legacy_checkpoint_path, None)

    def load_checkpoint(self) -> dict | None:
        """The checkpoint {agent, rows, task_random, config, ...}, checked for structure
        (None if the run has none yet).  Whether it fits the run: build.check_checkpoint and build.restore_agent."""
        from ..statefile import StateFileError, load

        p = self.checkpoint_path
        if p.exists() or p.is_symlink():
            try:
                self._regular(p, "checkpoint", 64 * 2**30)
                state = load(p)
            except StateFileError as e:
                raise RunError(f"{_one_line(e)} (a damaged or foreign checkpoint)") from None
        elif self.legacy_checkpoint_path.exists() or self.legacy_checkpoint_path.is_symlink():
            state = self._load_legacy()
        else:
            return None
        where = p if p.exists() else self.legacy_checkpoint_path
        state = self._check_checkpoint(state, where)
        try:
            self._verify(where)
        except RunError:
            self._explain_checkpoint(state)  # another run's: say how it differs, if it can
            raise
        return state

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

    def _load_legacy(self):
        """An old checkpoint.pkl, read without unpickling (statefile.read_plain_pickle:
        plain data and numpy arrays of plain dtypes, nothing that runs code)."""
        from ..statefile import StateFileError, read_plain_pickle

        p = self.legacy_checkpoint_path
        self._regular(p, "checkpoint", 64 * 2**30)
        try:
            return read_plain_pickle(p)
        except StateFileError as e:
            raise RunError(f"{_one_line(e)} (an old or foreign checkpoint; this version "
                           f"cannot restore it: train again)") from None

    def _check_checkpoint(self, state, p: Path) -> dict:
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
            problem = _row_problem(row, i + 1)
            if problem:
                raise RunError(f"{p}: damaged checkpoint: metrics row {i + 1}: {problem}")
        episode = state["agent"].get("episode")
        if isinstance(episode, bool) or not isinstance(episode, int) or episode < len(rows):
            raise RunError(f"{p}: damaged checkpoint: agent.episode = {episode!r} with "
                           f"{len(rows)} episodes in its metrics rows")
        tr = state["task_random"]
        if tr is not None:
            from ..statefile import StateFileError, check_generator_state

            try:  # numpy trusts the index `pos`: a crafted one crashes the process
                check_generator_state(tr, "task_random", legacy=True)
            except StateFileError as e:
                raise RunError(f"{p}: damaged checkpoint: {e}") from None
            try:
                np.random.RandomState().set_state(tr)
            except (TypeError, ValueError, KeyError, IndexError) as e:
                raise RunError(f"{p}: damaged checkpoint: task_random: {_one_line(e)}") \
                    from None
        return state

    # -- metrics and status ----------------------------------------------------------------------

    def write_metrics(self, rows: list[dict], sync: bool = True) -> None:
        """sync=False: no fsync (fileio.write_bytes), for the per-episode rewrite that a
        --resume rebuilds from the checkpoint."""
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: format_cell(row.get(k)) for k in METRIC_FIELDS})
        self.put(self.metrics_path, buf.getvalue().encode("utf-8"), sync=sync)

    def read_metrics(self) -> list[dict]:
        p = self.metrics_path
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{self.path}: no metrics.csv (the run has not finished an episode)")
        text = self._read_text(p, "metrics file")
        try:
            reader = csv.reader(io.StringIO(text, newline=""))
            header = next(reader, None)
            if header is None:
                raise RunError(f"{p}: damaged: empty file (no header)")
            unknown = [h for h in header if h not in METRIC_FIELDS]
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
                problem = _row_problem(row, len(rows) + 1)
                if problem:
                    raise RunError(f"{p}:{n}: damaged: {problem}")
                rows.append(row)
        except csv.Error as e:
            raise RunError(f"{p}: damaged: {_one_line(e)}") from None
        self._verify(p, text.encode("utf-8"))
        if self.status_path.exists() or self.status_path.is_symlink():
            st = self.status()  # written after metrics.csv: never ahead, at most one behind
            done = st["episodes_done"]  # (and not behind once complete: the last write)
            if not done <= len(rows) <= done + (0 if st["complete"] else 1):
                raise RunError(f"{p}: {len(rows)} episodes, {self.status_path.name} says "
                               f"{done} were done: not one run's records (another run's or "
                               f"an edited file)")
        return rows

    def write_status(self, done: int, planned: int, sync: bool = True) -> None:
        self.put(self.status_path, (json.dumps(
            {"episodes_done": done, "episodes_planned": planned, "complete": done >= planned},
            indent=2) + "\n").encode("utf-8"), sync=sync)

    def status(self) -> dict:
        p = self.status_path
        if not p.exists() and not p.is_symlink():
            return {"episodes_done": 0, "episodes_planned": None, "complete": False}
        text = self._read_text(p, "status file", 2**20)
        try:
            st = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise RunError(f"{p}: damaged: not valid JSON ({_one_line(e)[:80]})") from None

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
        self._verify(p, text.encode("utf-8"))
        return st


# ------------------------------------------------------------------------------ checks

_INT_FIELDS = {"episode", "steps", "greedy_steps"}
_BOOL_FIELDS = {"success", "collision", "timeout", "greedy_success", "greedy_collision"}


def _row_problem(row, episode: int) -> str | None:
    """Why a metrics row is not one (None if it is)."""
    if not isinstance(row, dict):
        return f"not a table ({type(row).__name__})"
    for k, v in row.items():
        if k not in METRIC_FIELDS:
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


def _episode_problem(z: dict) -> str | None:
    """Why the arrays of an episode file are not a stored episode (None if they are)."""
    kinds = sorted({k.split("_", 1)[0] for k in z})
    if not kinds or any(k not in ("train", "greedy") for k in kinds):
        return "unexpected arrays " + ", ".join(sorted(z))[:80]
    for kind in kinds:
        a = {f: z.get(f"{kind}_{f}") for f in ("pose", "qpos", "qvel", "action", "reward",
                                               "outcome")}
        missing = [f for f, v in a.items() if v is None]
        if missing:
            return f"{kind} rollout lacks {', '.join(missing)}"
        if a["reward"].ndim != 1 or a["reward"].dtype.kind != "f":
            return f"{kind}_reward is not a float vector"
        if not np.all(np.isfinite(a["reward"])):
            return f"{kind}_reward holds values that are not finite"
        q = z.get(f"{kind}_q")
        if q is not None and q.dtype.kind == "f" and not np.all(np.isfinite(q)):
            return f"{kind}_q holds values that are not finite"
        T = len(a["reward"])
        for f, cols in (("pose", 3), ("qpos", None), ("qvel", None)):
            v = a[f]
            if v.ndim != 2 or v.shape[0] != T + 1 or (cols and v.shape[1] != cols) \
                    or v.dtype.kind != "f":
                return f"{kind}_{f} has shape {v.shape} {v.dtype}, expected ({T + 1}, ...)"
            if not np.all(np.isfinite(v)):
                return f"{kind}_{f} holds values that are not finite"
        if a["action"].shape != (T,) or a["action"].dtype.kind not in "iu":
            return f"{kind}_action has shape {a['action'].shape}, expected ({T},)"
        if a["outcome"].ndim != 0 or a["outcome"].dtype.kind != "U" \
                or str(a["outcome"]) not in OUTCOMES:
            return f"{kind}_outcome is not one of {', '.join(OUTCOMES)}"
    return None


def _plain(v):
    """A metrics value as a plain Python scalar (numpy scalars are not stored as such)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def _provenance() -> dict:
    from .provenance import collect

    return collect()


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
