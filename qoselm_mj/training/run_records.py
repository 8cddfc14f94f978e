"""A run's records of what the project wrote into it (RUN/manifest.json).

Every write into the run names the file and its new sha256 in manifest.json first (beside
the old one: after a kill either is the run's), then writes it; a group (an episode's
files) is one manifest write.  So a file the run did not write (another run's, an edited
one, a user's file with a look-alike name) is told apart from the run's own, and --force
deletes only what the records name.  Runs made before manifest.json are read as before
(written by name, not checked).

Every write of a run goes through `Records.put` (its only writer of files: write_bytes
and write_text are looked up here).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import stat
from pathlib import Path

from ..fileio import write_bytes, write_text
from .run_layout import MANIFEST, PART, SUBDIRS, RunError, RunLayout, one_line, safe_rel
from .run_lock import lock_key

MANIFEST_FORMAT = "qoselm-mj run records"
_SHA = re.compile(r"[0-9a-f]{64}")


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _write_or_delete(p: Path, data: bytes | None, suffix: str | None,
                     sync: bool = True) -> None:
    if data is None:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    else:
        write_bytes(p, data, suffix=suffix, sync=sync)


def _writers_part(rel: str, doc: dict | None) -> bool:
    """Is a temporary file of `rel` one a writer of the run left (killed)?  Those of
    manifest.json (the records' own), and of the files the records name as being
    written when the writer stopped."""
    return rel == MANIFEST or (doc is not None and rel in doc["writing"])


class Records:
    _landed: dict = {}  # (realpath of a run, pid) -> {name: sha256} this process wrote

    def __init__(self, layout: RunLayout):
        self.layout = layout
        self._doc = None  # manifest.json as last read or written (a dict), or None
        self._batch = None  # the writes held by recording()

    # -- manifest.json itself -----------------------------------------------------------------

    def read(self, fresh: bool = False) -> dict | None:
        """manifest.json, checked: {"files": {name: [sha256, ...]}, "writing": [name, ...]}
        (None for a run made before runs kept records).  A name has two digests while its
        file is being written (the old and the new content: after a kill either is the
        run's); "writing" names the files of the last group written."""
        if self._doc is not None and not fresh:
            return self._doc
        p = self.layout.manifest_path
        if not self.layout.present(p):
            self._doc = None
            return None
        doc, _ = self.layout.read_json(p, "record of the run's files", 64 * 2**20)
        files = doc.get("files") if isinstance(doc, dict) else None
        writing = doc.get("writing") if isinstance(doc, dict) else None
        ok = (isinstance(files, dict) and isinstance(writing, list)
              and doc.get("format") == MANIFEST_FORMAT and doc.get("version") == 1
              and all(isinstance(k, str) and safe_rel(k) and isinstance(v, list) and v
                      and all(isinstance(d, str) and _SHA.fullmatch(d) for d in v)
                      for k, v in files.items())
              and all(isinstance(w, str) and w in files for w in writing))
        if not ok:
            raise RunError(f"{p}: damaged: not a run's records (format {MANIFEST_FORMAT!r}, "
                           f"version 1, files: name -> sha256 list, writing)")
        self._doc = doc
        return doc

    def write(self, doc: dict) -> None:
        write_text(self.layout.manifest_path, json.dumps(doc, separators=(",", ":")) + "\n")
        self._doc = doc

    def forget(self) -> None:
        """The records were deleted (--force): nothing is cached."""
        self._doc = None

    def digest_on_disk(self, rel: str) -> str | None:
        """sha256 of RUN/<rel> if it is a regular file (None if not there or not one)."""
        p = self.layout.path / rel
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

    # -- settling a group after it landed (or a writer was killed) ---------------------------

    def _settle(self, doc: dict) -> bool:
        """Reduce the names of the last group written to the content that landed (known
        to this process, else hashed on disk); True if the records changed."""
        if not doc["writing"]:
            return False
        landed = Records._landed.get(lock_key(self.layout), {})
        for rel in doc["writing"]:
            have = doc["files"][rel]
            d = landed.get(rel)
            if d not in have:
                d = self.digest_on_disk(rel)
            if d in have:
                doc["files"][rel] = [d]
            elif d is None and len(have) == 1:  # a new file that never landed
                del doc["files"][rel]
            # else: a file the records do not name as it is: left for readers to refuse
        doc["writing"] = []
        return True

    def settle(self) -> None:
        """At the end of a writer's lock: the last group landed (records settled)."""
        with contextlib.suppress(OSError, RunError):
            doc = self.read(fresh=True)
            if doc is not None and self._settle(doc):
                self.write(doc)

    def forget_landed(self) -> None:
        """A writer's lock ends (or a new writer starts): this process's knowledge of what
        it landed goes; the disk is the truth."""
        Records._landed.pop(lock_key(self.layout), None)

    # -- writing -----------------------------------------------------------------------------

    @contextlib.contextmanager
    def recording(self):
        """Hold the writes of the block (put) and land them together: one manifest.json
        write naming each file's old and new sha256, then the files in order.  Nothing is
        written if the block raises."""
        if self._batch is not None:
            yield
            return
        self._batch = []
        try:
            yield
            batch = self._batch
        finally:
            self._batch = None
        self.land(batch)

    def put(self, path, data: bytes | None, suffix: str | None = None,
            sync: bool = True) -> None:
        """Write `data` to `path` (a file in the run) atomically, recorded in manifest.json
        (data None: delete it once its group lands).  sync=False: renamed into place
        without an fsync (fileio.write_bytes), for the files a --resume rebuilds from the
        checkpoint."""
        if self._batch is not None:
            self._batch.append((Path(path), data, suffix, sync))
        else:
            self.land([(Path(path), data, suffix, sync)])

    def land(self, batch: list, new: bool = False) -> None:
        """Write a group: the records first (every file's old and new sha256), then the
        files.  new: the records start afresh (a run being created)."""
        if not batch:
            return
        doc = None if new else self.read(fresh=True)
        if doc is None and not new:  # a run made before runs kept records: as then
            for p, data, suffix, sync in batch:
                _write_or_delete(p, data, suffix, sync)
            return
        if doc is None:
            doc = {"format": MANIFEST_FORMAT, "version": 1, "files": {}, "writing": []}
        self._settle(doc)
        digests = []
        for p, data, _, _ in batch:
            rel = self.layout.rel(p)
            if not safe_rel(rel) or rel in (MANIFEST, ".lock"):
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
        self.write(doc)
        landed = Records._landed.setdefault(lock_key(self.layout), {})
        for (p, data, suffix, sync), (rel, d) in zip(batch, digests):
            landed.pop(rel, None)
            _write_or_delete(p, data, suffix, sync)
            if d is not None:
                landed[rel] = d

    # -- reading: is a file the run's? ---------------------------------------------------------

    def is_recorded(self, path) -> bool:
        """Is `path` (a file in the run) one its records name as it is?  A file that is
        not there counts as recorded (nothing of anyone's to lose); so does any file of
        a run made before the records (written by name, as then)."""
        p = Path(path)
        if not p.exists() and not p.is_symlink():
            return True
        doc = self.read(fresh=True)
        if doc is None:
            return True
        rel = self.layout.rel(p)
        want = doc["files"].get(rel)
        return bool(want) and self.digest_on_disk(rel) in want

    def verify(self, p: Path, data: bytes | None = None) -> None:
        """Refuse a file the run's records do not name as it is: another run's, a copied
        or an edited one (after the per-file checks, which say what is damaged).  A run
        without records (made before them) is not checked here."""
        rel = self.layout.rel(p)
        got = _sha(data) if data is not None else self.digest_on_disk(rel)
        want = None
        for fresh in (False, True):  # a writer may have landed a group since the last read
            doc = self.read(fresh=fresh)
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

    # -- the folder as a whole: empty, foreign files, a killed writer's leftovers ------------

    def is_empty(self) -> bool:
        """Not there, or a directory holding nothing but a writer's lock file, its records
        and the temporary files of a writer killed before its first file landed (a run
        killed while writing config.toml is started afresh, not "not a run directory").
        A temporary file counts as a writer's only where the records name its file as
        being written (a user's `.config.toml.mybackup.part` makes a folder not empty)."""
        path = self.layout.path
        if not path.is_dir():
            return True
        try:
            doc = self.read(fresh=True)
        except RunError:
            return False
        for e in path.iterdir():
            if e.name == ".lock" or (e.name == MANIFEST and doc is not None):
                continue
            m = PART.fullmatch(e.name)
            try:
                st = os.lstat(e)
            except OSError:
                return False
            if not (m and stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid()
                    and _writers_part(m.group("name"), doc)):
                return False
        return True

    def foreign_files(self) -> list[str]:
        """Paths (relative to the run) of everything the project did not write: what its
        records (manifest.json) do not name as it is.  A run made before the records
        cannot tell (RunError)."""
        doc = self.read(fresh=True)
        if doc is None:
            raise RunError(f"{self.layout.path}: made before runs kept records of their "
                           f"files ({MANIFEST}), so --force cannot tell the run's files from "
                           f"yours; refusing to delete it (delete or move it yourself)")

        def ours(rel: str, e: Path) -> bool:
            try:
                st = os.lstat(e)
            except OSError:
                return False
            if not stat.S_ISREG(st.st_mode):
                return False
            m = PART.fullmatch(e.name)
            if m:  # a killed writer's temporary file (of a file it was writing)
                base = rel[:len(rel) - len(e.name)] + m.group("name")
                return st.st_uid == os.getuid() and _writers_part(base, doc)
            if rel in (".lock", MANIFEST):
                return True
            want = doc["files"].get(rel)
            return bool(want) and self.digest_on_disk(rel) in want

        foreign = []
        for e in sorted(self.layout.path.iterdir()):
            if e.name in SUBDIRS and e.is_dir() and not e.is_symlink():
                foreign += [f"{e.name}/{f.name}" for f in sorted(e.iterdir())
                            if not ours(f"{e.name}/{f.name}", f)]
            elif not ours(e.name, e):
                foreign.append(e.name)
        return foreign

    def remove_stale_parts(self) -> list[str]:
        """After a killed writer (lock held): delete its temporary files, those of the
        files its records name as being written (and of manifest.json), owned by this
        user, and settle the records to what landed.  Any other file named like ours
        stays (a user's `.config.toml.mybackup.part`); so does everything in a run made
        before the records."""
        lay = self.layout
        self.forget_landed()  # a new writer: the disk is the truth
        doc = self.read(fresh=True)
        removed = []
        for d, sub in ((lay.path, None), (lay.episodes_dir, "episodes"),
                       (lay.arenas_dir, "arenas")):
            if not d.is_dir() or d.is_symlink():
                continue
            for f in d.iterdir():
                m = PART.fullmatch(f.name)
                if not m or not _writers_part((sub + "/" if sub else "") + m.group("name"),
                                              doc):
                    continue
                with contextlib.suppress(OSError):
                    st = os.lstat(f)
                    if stat.S_ISREG(st.st_mode) and st.st_uid == os.getuid():
                        f.unlink()
                        removed.append(str(f.relative_to(lay.path)))
        if doc is not None and self._settle(doc):
            self.write(doc)
        return removed
