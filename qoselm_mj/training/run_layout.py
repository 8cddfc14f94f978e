"""A run directory's layout: the names of its files and the safe way to read one.

Every other part of a run (training.rundir) finds its files here and reads them through
`regular` / `read_text`: a regular file (not a link), of a bounded size, refused with a
one-line RunError naming it; nothing is read or written through a link inside a run
(`check_folders`).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from ..errors import QoselmError

MAX_TEXT_BYTES = 256 * 2**20  # metrics.csv, config.toml, status.json, scenario.json
MANIFEST = "manifest.json"
# The run's folders and the names of the files in them.
SUBDIRS = {"episodes": re.compile(r"\d{6,}\.npz"), "arenas": re.compile(r"\d{6,}\.xml")}
# atomic_path's temporary files: ".<name>.<8 random characters>.part<suffix>"
PART = re.compile(r"\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.part(\.[a-z0-9]+)?")


class RunError(QoselmError, ValueError):
    """A run directory problem (one-line message)."""


def one_line(e) -> str:
    return " ".join(str(e).split())


def safe_rel(rel: str) -> bool:
    """A name the records may hold: a file in the run, or in its episodes/ or arenas/."""
    parts = rel.split("/")
    if any(x in ("", ".", "..") for x in parts):
        return False
    return len(parts) == 1 or (len(parts) == 2 and parts[0] in SUBDIRS)


class RunLayout:
    """The paths of one run directory's files, and reading them safely."""

    def __init__(self, path):
        self.path = Path(path)

    # -- names ---------------------------------------------------------------------------------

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

    def rel(self, p) -> str:
        """`p` (a file in the run) as the records name it: relative, with '/'."""
        p = Path(p)
        try:
            rel = p.relative_to(self.path)
        except ValueError:
            rel = Path(os.path.realpath(p.parent), p.name).relative_to(
                os.path.realpath(self.path))
        return rel.as_posix()

    # -- reading files safely ------------------------------------------------------------------

    def check_folders(self) -> None:
        """Raise RunError if a folder of the run (episodes/, arenas/) is a symbolic link or
        not a folder: nothing is read or written through a link inside a run (lstat)."""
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

    def folder(self, d: Path) -> Path:
        """Make a folder of the run (episodes/, arenas/) if it is not there; refuse a link."""
        try:
            d.mkdir(exist_ok=True)
        except FileExistsError:
            pass
        except OSError as e:
            raise RunError(f"{d}: cannot create: {e.strerror or e}") from None
        self.check_folders()
        return d

    def regular(self, p: Path, what: str, max_bytes: int) -> int:
        """Raise RunError unless p is a regular file (not a link) of at most max_bytes."""
        if p.parent != self.path:
            self.check_folders()
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            raise RunError(f"{p}: no {what}") from None
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        if stat.S_ISLNK(st.st_mode):
            raise RunError(f"{p}: is a symbolic link; a run directory's files are read only "
                           f"as regular files")
        if not stat.S_ISREG(st.st_mode):
            raise RunError(f"{p}: not a regular file")
        if st.st_size > max_bytes:
            raise RunError(f"{p}: {st.st_size / 1e6:.0f} MB, more than a {what} can be")
        return st.st_size

    @staticmethod
    def present(p: Path) -> bool:
        """Something is at p (a file, a folder, a link even if broken)."""
        return p.exists() or p.is_symlink()

    def read_json(self, p: Path, what: str, max_bytes: int) -> tuple:
        """(the JSON document at p, its text), refused in one line if it is not a regular
        file, too big, not UTF-8 or not JSON."""
        import json

        text = self.read_text(p, what, max_bytes)
        try:
            return json.loads(text), text
        except (ValueError, RecursionError) as e:
            raise RunError(f"{p}: damaged: not valid JSON ({one_line(e)[:80]})") from None

    def read_text(self, p: Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
        self.regular(p, what, max_bytes)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise RunError(f"{p}: damaged {what}: not UTF-8 text (byte {e.start})") from None
