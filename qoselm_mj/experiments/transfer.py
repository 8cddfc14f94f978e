"""A run directory sent to a worker without this file system, and brought back whole
(qoselm_mj.experiments.executor's Ray engine).

    packed = pack(run_dir)                       # here: the folder as data
    unpack(packed, tmp / "run")                  # on the worker: a copy to train in
    changes = tree(tmp / "run", packed)          # on the worker: what the task changed
    install(run_dir, changes, packed["stat"])    # here: swapped in at once

install builds the new directory beside the old one and exchanges the two in one step,
so a run directory is always either as it was or complete; a directory that changed here
while its copy was away is left as it is (InstallError).
"""

from __future__ import annotations

import ctypes
import errno
import os
import shutil
import stat
import tempfile
from pathlib import Path

from ..fileio import deferred_interrupt, umask


def _walk(root: Path):
    """(directories, regular files) under root, as relative POSIX paths; no links."""
    dirs, files = [], []
    for d, dnames, fnames in os.walk(root):
        base = Path(d)
        dnames[:] = sorted(n for n in dnames if not (base / n).is_symlink())
        dirs += [(base / n).relative_to(root).as_posix() for n in dnames]
        files += [(base / n).relative_to(root).as_posix() for n in sorted(fnames)
                  if (base / n).is_file() and not (base / n).is_symlink()]
    return dirs, files


def _stat(root: Path, files=None) -> dict:
    """What a folder holds, cheaply: {relative path: (size, mtime)} (files: its plain
    files, where the caller has walked it already)."""
    if files is None:
        _, files = _walk(root)
    out = {}
    for rel in files:
        st = (root / rel).stat()
        out[rel] = (st.st_size, st.st_mtime_ns)
    return out


def pack(path, skip_episodes: bool = False):
    """A file or folder as data to send; None where nothing is there.  skip_episodes
    leaves out a run directory's trajectories (an input run is read for its agent)."""
    p = Path(path)
    if p.is_file():
        return {"kind": "file", "name": p.name, "data": p.read_bytes()}
    if not p.is_dir():
        return None
    dirs, files = _walk(p)
    stat_now = _stat(p, files)  # of everything there, before any is left out
    if skip_episodes:
        from ..training.rundir import RunDir

        ep = RunDir(p).episodes_dir.relative_to(p).as_posix()
        dirs = [d for d in dirs if d != ep and not d.startswith(ep + "/")]
        files = [f for f in files if not f.startswith(ep + "/")]
    return {"kind": "dir", "dirs": dirs, "files": {f: (p / f).read_bytes() for f in files},
            "stat": stat_now}


def _relative(rel: str) -> str:
    """A path inside the folder (what pack and tree write): no absolute path, no '..'."""
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or ".." in parts:
        raise InstallError(f"refusing a path outside the run directory: {rel!r}")
    return rel


def unpack(packed: dict, dest: Path) -> Path:
    """Write what pack made under dest; returns the file's or folder's path."""
    dest.mkdir(parents=True, exist_ok=True)
    for rel in [*packed.get("dirs", ()), *packed.get("files", ()),
                *([packed["name"]] if packed["kind"] == "file" else [])]:
        _relative(rel)
    if packed["kind"] == "file":
        out = dest / packed["name"]
        out.write_bytes(packed["data"])
        return out
    for d in packed["dirs"]:
        (dest / d).mkdir(parents=True, exist_ok=True)
    for rel, data in packed["files"].items():
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        (dest / rel).write_bytes(data)
    return dest


def tree(path: Path, shipped) -> dict:
    """The run directory a task left: its folders, the files that changed or are new
    (with their bytes) and the unchanged ones (by name only)."""
    if not path.is_dir():
        return {"dirs": [], "files": {}, "keep": [], "exists": False}
    before = (shipped or {"files": {}})["files"]
    dirs, files = _walk(path)
    changed, keep = {}, []
    for rel in files:
        data = (path / rel).read_bytes()
        if before.get(rel) == data:
            keep.append(rel)
        else:
            changed[rel] = data
    return {"dirs": dirs, "files": changed, "keep": keep, "exists": True}


class InstallError(RuntimeError):
    """A run directory that cannot take what its worker left (it changed meanwhile)."""


def install(target: Path, changes: dict, shipped_stat) -> None:
    """Make `target` what the worker left: built beside it, then swapped in at once."""
    now = _stat(target) if target.is_dir() else None
    if now != shipped_stat:
        raise InstallError(f"{target} changed while its run was away; left as it is")
    if not changes["exists"]:
        return
    for rel in [*changes["dirs"], *changes["keep"], *changes["files"]]:
        _relative(rel)
    parent = target.parent
    parent.mkdir(parents=True, exist_ok=True)
    # A new folder of our own beside the target (never one that was there already).
    stage = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.incoming-"))
    try:
        os.chmod(stage, stat.S_IMODE(target.stat().st_mode) if target.is_dir()
                 else 0o777 & ~umask())
        for d in changes["dirs"]:
            (stage / d).mkdir(parents=True, exist_ok=True)
        for rel in changes["keep"]:  # files are replaced by rename, never rewritten: link them
            try:
                os.link(target / rel, stage / rel)
            except OSError:
                shutil.copy2(target / rel, stage / rel)
        for rel, data in changes["files"].items():
            with open(stage / rel, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        if target.is_dir():
            _carry_unshipped(target, stage)
        with deferred_interrupt():
            if target.exists():
                _exchange(stage, target)  # stage now holds the old directory
                shutil.rmtree(stage)
            else:
                os.rename(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


def _carry_unshipped(target: Path, stage: Path) -> None:
    """What a worker never saw (links, special files, and what is under linked folders:
    pack sends only plain files and folders) goes into the new directory as it is, hard
    linked, so the swap deletes nothing of the old directory but what the task replaced."""
    dirs, files = _walk(target)
    shipped = set(dirs) | set(files)
    for d, dnames, fnames in os.walk(target):
        base = Path(d)
        for name in dnames + fnames:
            rel = (base / name).relative_to(target).as_posix()
            if rel in shipped or (stage / rel).exists() or (stage / rel).is_symlink():
                continue
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(base / name, stage / rel, follow_symlinks=False)
            except OSError as e:
                raise InstallError(f"{target}: cannot keep {rel} ({e.strerror or e}); left "
                                   f"as it is") from None


def _exchange(a: Path, b: Path) -> None:
    """Swap two directories atomically (Linux renameat2); elsewhere two renames."""
    try:
        f = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        f = None
    if f is not None:
        f.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        at_fdcwd, rename_exchange = -100, 2
        if f(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
            raise OSError(err, os.strerror(err), str(b))
    old = a.with_name(a.name + ".old")
    os.rename(b, old)
    os.rename(a, b)
    os.rename(old, a)
