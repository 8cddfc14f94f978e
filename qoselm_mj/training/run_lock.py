"""The writer's lock of a run directory: one process writes a run at a time.

RUN/.lock and the run directory itself are held with fcntl.flock by the one process
writing the run; .lock names that process.  The lock dies with its process (also on
kill -9).  A process's own locks are kept in a registry (`WriterLock._held`), so the
lock is re-entrant within a process (demo trains, renders and reports under one lock)
and a forked child holds nothing.
"""

from __future__ import annotations

import contextlib
import errno
import os

from .run_layout import RunError, RunLayout


def lock_key(layout: RunLayout) -> tuple:
    """(realpath of the run, pid): whose a lock (or a group of writes) is."""
    return os.path.realpath(layout.path), os.getpid()  # a forked child holds nothing


class WriterLock:
    _held: dict = {}  # (realpath of a run, pid) -> [fd, depth]: this process's locks

    def __init__(self, layout: RunLayout):
        self.layout = layout

    def held(self) -> bool:
        return lock_key(self.layout) in WriterLock._held

    @contextlib.contextmanager
    def hold(self, command: str):
        """Hold the lock for the block; yields True where this block took it, False where
        the process already held it (re-entered).  A second process asking for it gets a
        RunError naming the holder's pid and command."""
        import fcntl

        key = lock_key(self.layout)
        if key in WriterLock._held:
            WriterLock._held[key][1] += 1
            try:
                yield False
            finally:
                WriterLock._held[key][1] -= 1
            return
        path, lock_path = self.layout.path, self.layout.lock_path
        try:  # the lock is on the directory itself: `rm RUN/.lock` cannot take it away
            dfd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        except OSError as e:
            raise RunError(f"{path}: cannot take the run's lock: "
                           f"{e.strerror or e}") from None
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC,
                         0o644)
        except OSError as e:
            os.close(dfd)
            what = "is a symbolic link" if e.errno == errno.ELOOP else (e.strerror or str(e))
            raise RunError(f"{path}: cannot take the run's lock {lock_path.name}: "
                           f"{what}") from None
        try:
            try:
                fcntl.flock(dfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunError(f"{path}: being written by another process "
                               f"({_holder(fd)}); one run directory is written by one "
                               f"process at a time") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()} {command}\n".encode(), 0)
            WriterLock._held[key] = [fd, 1]
            try:
                yield True
            finally:
                del WriterLock._held[key]
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # releases the flocks
            os.close(dfd)


def _holder(fd: int) -> str:
    """Who holds the lock, as its .lock file names it ("pid N, command")."""
    holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
    pid, _, cmd = holder.partition(" ")
    return f"pid {pid}" + (f", {cmd}" if cmd else "") if pid else "another process"
