"""Writing files so that nothing half-written is ever left behind.

Every output goes to a temporary file in the destination's directory and is renamed over
the destination only when complete (os.replace is atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from .errors import QoselmError


class OutputError(QoselmError, OSError):
    """An output path cannot be written (one-line message naming it)."""


def check_writable(path) -> Path:
    """Raise OutputError unless `path` could be created (its directory exists and is writable)."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OutputError(f"{p}: is a directory")
    if not parent.is_dir():
        raise OutputError(f"{p}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{p}: directory {parent} is not writable")
    return p


# A run directory's records (training.rundir writes them): never a command's output.
RUN_RECORDS = ("config.toml", "metrics.csv", "checkpoint.npz", "checkpoint.pkl",
               "status.json", "scenario.xml", "scenario.json", ".lock", "manifest.json")


def run_holding(path) -> Path | None:
    """The run directory whose record `path` is (RUN/config.toml, RUN/metrics.csv, ...,
    RUN/episodes/*, RUN/arenas/*), else None.  A run: a folder with config.toml beside
    status.json, checkpoint.npz or scenario.json."""
    p = Path(os.path.realpath(path))
    for d, rec in ((p.parent, p.name in RUN_RECORDS),
                   (p.parent.parent, p.parent.name in ("episodes", "arenas"))):
        if rec and (d / "config.toml").is_file() and any(
                (d / n).exists() for n in ("status.json", "checkpoint.npz", "scenario.json")):
            return d
    return None


def check_output(path, force: bool = False) -> Path:
    """check_writable, and: a run's own record is never an output (OutputError); an
    existing file is replaced only with force."""
    p = check_writable(path)
    run = run_holding(p)
    if run is not None:
        raise OutputError(f"{p}: a record of the run {run}; a command's output never "
                          f"replaces it")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputError(f"{p}: already exists (use --force to overwrite it)")
    return p


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to `path`; on success rename it to `path`."""
    p = check_writable(path)
    suffix = suffix if suffix is not None else "".join(p.suffixes[-1:])
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part" + suffix, dir=p.parent)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, p)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None and not e.filename:
            # e.g. ENOSPC from a write or fsync: name the file that could not be written
            raise type(e)(e.errno, f"{e.strerror or e} (not written)", str(p)) from None
        raise


def umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path, text: str, sync: bool = True) -> None:
    """Write text atomically, with an fsync before the rename (see write_bytes)."""
    write_bytes(path, text.encode("utf-8"), sync=sync)


def write_bytes(path, data: bytes, suffix: str | None = None, sync: bool = True) -> None:
    """Write bytes atomically (temporary file beside `path`, fsync, rename).

    sync=False leaves out the fsync (about 8 ms on an ext4 disk): the rename still makes
    the file whole after a kill (also -9), but after a power loss it may be an older or an
    empty version -- for records rebuilt from another (a run's metrics.csv and status.json
    from its checkpoint, which is written before them with its fsync)."""
    with atomic_path(path, suffix) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            if sync:
                f.flush()
                os.fsync(f.fileno())


@contextlib.contextmanager
def deferred_interrupt():
    """Hold Ctrl-C (SIGINT) until the block ends, then give it to the handler it was for.

    For a group of writes that must land together (an episode's files, checkpoint,
    metrics and status; a run directory swapped in whole): an interrupt in the middle of
    a zip or a rename would leave them between two states, or turn into another error on
    the way out.  After the block the held signal goes to the handler that was installed
    (Python's default raises KeyboardInterrupt), also when the block raised.  Outside
    the main thread (signals cannot be handled there), or where SIGINT is ignored (a
    background job) or left to the system, the block runs as it is.
    """
    import signal
    import threading

    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or not callable(previous):
        yield
        return
    caught = []
    signal.signal(signal.SIGINT, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            previous(*caught[0])
