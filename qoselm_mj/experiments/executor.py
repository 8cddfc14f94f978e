"""Where a sweep's runs execute: local processes or a Ray cluster (`--engine local|ray`).

    with session("ray", jobs=2, address=None) as ex:    # a local Ray for this block
        results = ex.map(fn, specs, desc="table1")     # {spec["name"]: fn's result}

A task is one run directory.  A spec is a plain dict with at least "name" and "path" (the
run directory on this machine) and optionally "inputs" ({key: path} of files or folders
the task reads, e.g. the run an agent starts from).  The task function is called as
fn(spec, local): local is None when it runs where the paths are (the local engine), or
{"path": ..., "inputs": {key: ...}} naming copies on the worker (Ray).  It returns a
picklable dict.

Ray workers need no shared file system: a task gets a copy of its run directory as it is
(so a run is resumed whichever engine started it) and of its inputs, trains in a
temporary folder, and returns the files it wrote; this process puts them into the run
directory under --out whole (built beside it, then swapped in: experiments.transfer), so a
run directory is always either as it was or complete.  Every node needs this package installed.

Failures are per task: an exception or a dead worker process is reported on stderr and
the task retried once, at the end of the queue; the sweep goes on, and SweepError lists
what failed twice.  Ctrl-C stops the workers (cancels the Ray tasks) and leaves every
finished run directory whole; the interrupted ones are resumed by the next call.  Each
worker process uses one BLAS thread.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import signal
import stat
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

from ..errors import QoselmError
from .transfer import InstallError, install, pack, tree, unpack

ENGINES = ("local", "ray")
BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
RETRIES = 1  # a failed task runs once more
_POLL_S = 0.5  # how often waiting loops wake (Ctrl-C is handled between waits)


class ExecutorError(QoselmError, ValueError):
    """An engine that cannot be used as asked (one-line message)."""


class SweepError(RuntimeError):
    """Some tasks failed even when retried.  .failures: one dict per failed task
    (name, path, attempts, error); .results: the results of the tasks that finished."""

    def __init__(self, failures: list[dict], results: dict, total: int):
        self.failures, self.results, self.total = failures, results, total
        shown = "; ".join(f"{f['name']} ({f['error']})" for f in failures[:3])
        more = f"; and {len(failures) - 3} more" if len(failures) > 3 else ""
        super().__init__(f"{len(failures)} of {total} runs failed twice: {shown}{more}")


def add_engine_args(p):
    """--engine and --address, for every command that runs a sweep."""
    p.add_argument("--engine", choices=ENGINES, default="local",
                   help="where the runs execute: local processes or Ray (default: %(default)s)")
    p.add_argument("--address", metavar="ADDR",
                   help="with --engine ray: the Ray cluster to use (HOST:6379 as `ray start "
                        "--head` prints it, or auto); default: a local Ray started for this "
                        "command and shut down after")


# ------------------------------------------------------------------------------ sessions

_ACTIVE: list = []


@contextlib.contextmanager
def session(engine: str | None = None, jobs: int = 1, address: str | None = None):
    """An engine for the block: local processes, or Ray (a local Ray with `jobs` CPUs
    started here and shut down at the end, or the cluster at `address`).

    engine None: the open session's engine, else local processes (so `reproduce all`
    starts Ray once for all its experiments).  An engine named is that engine: the open
    session where it is the same engine and address, else a new one for the block (so
    `bench sweep --engine ray` times local processes inside its Ray session).
    """
    if engine is not None and engine not in ENGINES:
        raise ExecutorError(f"--engine: unknown engine {engine!r}; choose from "
                            f"{', '.join(ENGINES)}")
    if address and engine != "ray":
        raise ExecutorError("--address names a Ray cluster: use it with --engine ray")
    if _ACTIVE:
        outer = _ACTIVE[-1]
        if engine is None or (engine, address) == (outer.engine, outer.address):
            yield outer
            return
    ex = _RayEngine(jobs, address) if engine == "ray" else _LocalEngine(jobs)
    _ACTIVE.append(ex)
    try:
        yield ex
    finally:
        _ACTIVE.remove(ex)
        ex.close()


class _Engine:
    engine = "local"
    address = None

    def map(self, fn, specs: list[dict], progress: bool = True, desc: str = "runs",
            already: int = 0) -> dict:
        """Run fn on every spec; {name: result}.  Raises SweepError after all tasks
        ended if some failed twice.  already: runs done before (the bar starts there)."""
        if specs:
            self.start()
        sweep = _Sweep(specs, progress, desc, already)
        try:
            if specs:
                self._run(fn, specs, sweep)
        finally:
            sweep.close()
        if sweep.failures:
            raise SweepError(sweep.failures, sweep.results, already + len(specs))
        return sweep.results

    def start(self):
        pass

    def close(self):
        pass


class _Sweep:
    """Book-keeping shared by the engines: results, attempts, failures, the bar."""

    def __init__(self, specs, progress, desc, already):
        self.specs, self.results, self.failures = specs, {}, []
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=already + len(specs), initial=already, desc=desc,
                            unit="run", dynamic_ncols=True, file=sys.stderr)

    def done(self, i: int, result) -> None:
        self.results[self.specs[i]["name"]] = result
        self._tick()

    def failed(self, i: int, attempt: int, error: str) -> bool:
        """Record a failed attempt; True if the task is to run again."""
        spec = self.specs[i]
        error = " ".join(str(error).split()) or "failed"
        if attempt <= RETRIES:
            self._say(f"run {spec['name']} failed ({error}); retrying it once")
            return True
        self._say(f"run {spec['name']} failed again ({error})")
        self.failures.append({"name": spec["name"], "path": str(spec["path"]),
                              "attempts": attempt, "error": error})
        self._tick()
        return False

    def _tick(self):
        if self.bar is not None:
            if self.failures:
                self.bar.set_postfix(failed=len(self.failures))
            self.bar.update(1)

    def _say(self, msg):
        line = f"qoselm-mj: {msg}"
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _call(fn, spec, local):
    """Run one task with one BLAS thread (numpy's and scipy's pools otherwise fight)."""
    from ..learn.learners import one_blas_thread

    with one_blas_thread():
        return fn(spec, local)


def describe(e: BaseException) -> str:
    """One line for an exception: its type, its message, where it was raised."""
    tb = e.__traceback__
    where = ""
    while tb is not None:
        where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}"
        tb = tb.tb_next
    msg = " ".join(str(e).split())
    return f"{type(e).__name__}: {msg}{where}" if msg else f"{type(e).__name__}{where}"


# ------------------------------------------------------------------------------ local

class _LocalEngine(_Engine):
    """jobs <= 1: in this process.  Otherwise a pool of `jobs` spawned worker processes,
    each running one task at a time, so a dead process is one task's failure."""

    def __init__(self, jobs: int):
        self.jobs = max(1, int(jobs or 1))
        self.pool = None  # started on the first sweep, kept for the session

    def close(self):
        if self.pool is not None:
            self.pool.stop()

    def _run(self, fn, specs, sweep):
        if self.jobs == 1:
            queue = deque((i, 1) for i in range(len(specs)))
            while queue:
                i, attempt = queue.popleft()
                try:
                    result = _call(fn, specs[i], None)
                except Exception as e:
                    if sweep.failed(i, attempt, describe(e)):
                        queue.append((i, attempt + 1))
                else:
                    sweep.done(i, result)
            return
        if self.pool is None:
            self.pool = _Pool(self.jobs)
        self.pool.run(fn, specs, sweep)


class _Worker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child,), daemon=True,
                                name="qoselm-mj worker")
        self.proc.start()
        child.close()
        self.task = None


def _worker_main(conn):
    """A local worker process: run tasks sent over `conn` until told to stop.  Ctrl-C
    (SIGINT, from the terminal or the parent) ends it quietly: the run's files are
    written atomically, and a file being written is removed, not left half done."""
    for k in BLAS_VARS:
        os.environ[k] = "1"
    with contextlib.suppress(KeyboardInterrupt):
        _worker_loop(conn)


def _worker_loop(conn):
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, spec = msg
        try:
            reply = ("ok", _call(fn, spec, None))
        except Exception as e:
            reply = ("error", describe(e))
        try:
            conn.send(reply)
        except Exception as e:  # an unpicklable result
            conn.send(("error", f"cannot send the result back: {describe(e)}"))


def _death(proc) -> str:
    proc.join(5)
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = str(-code)
        return f"worker process killed by {name}"
    return f"worker process exited with status {code}"


class _Pool:
    def __init__(self, jobs):
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.jobs = jobs
        self.workers: list[_Worker] = []

    def run(self, fn, specs, sweep):
        from multiprocessing.connection import wait

        queue = deque((i, 1) for i in range(len(specs)))
        try:
            while queue or any(w.task for w in self.workers):
                for w in self.workers:
                    if w.task is None and queue:
                        w.task = queue.popleft()
                        w.conn.send((fn, specs[w.task[0]]))
                while queue and len(self.workers) < self.jobs:
                    w = _Worker(self.ctx)
                    self.workers.append(w)
                    w.task = queue.popleft()
                    w.conn.send((fn, specs[w.task[0]]))
                busy = [w for w in self.workers if w.task]
                ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], _POLL_S)
                for w in busy:
                    if w.conn not in ready and w.proc.sentinel not in ready:
                        continue
                    (i, attempt), reply = w.task, None
                    try:
                        if w.conn.poll():
                            reply = w.conn.recv()
                    except (EOFError, OSError):
                        reply = None
                    w.task = None
                    if reply is None:  # the process died with the task
                        self.workers.remove(w)
                        reply = ("error", _death(w.proc))
                    if reply[0] == "ok":
                        sweep.done(i, reply[1])
                    elif sweep.failed(i, attempt, reply[1]):
                        queue.append((i, attempt + 1))
        except BaseException:
            self.interrupt()
            raise

    def interrupt(self):
        """Ctrl-C: interrupt every worker, give them a moment, then stop them."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                if w.proc.is_alive():
                    os.kill(w.proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 10
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
        self.stop()

    def stop(self):
        for w in self.workers:
            with contextlib.suppress(OSError, ValueError):
                if w.proc.is_alive() and w.task is None:
                    w.conn.send(None)
        for w in self.workers:
            w.proc.join(10)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()
        self.workers = []


# ------------------------------------------------------------------------------ Ray

def _import_ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError("--engine ray needs Ray: pip install -e '.[cluster]'") from None
    return ray


class _RayEngine(_Engine):
    engine = "ray"

    def __init__(self, jobs: int, address: str | None):
        self.ray = _import_ray()  # a clear error now, not after the first experiment
        self.jobs, self.address = max(1, int(jobs or 1)), address
        self.started = self.connected = False
        self.cpus = None

    def start(self):
        """Start (or connect to) Ray: on the first sweep with something to run."""
        import logging

        if self.connected:
            return
        ray = self.ray
        if not ray.is_initialized():
            kw = dict(log_to_driver=False, logging_level=logging.WARNING)
            if not self.address:  # a new local Ray, even where a `ray start` one runs
                kw.update(address="local", num_cpus=self.jobs, include_dashboard=False)
            else:
                _check_reachable(self.address)
                kw.update(address=self.address)
            try:
                ray.init(**kw)
            except (ConnectionError, ValueError, RuntimeError) as e:
                where = f"--address {self.address}" if self.address else "a local Ray"
                raise ExecutorError(f"{where}: cannot start or reach a Ray cluster: "
                                    f"{' '.join(str(e).split())[:300]}") from None
            self.started = True
        self.connected = True
        self.cpus = int(ray.cluster_resources().get("CPU", 0))
        self.remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)

    def close(self):
        if self.started:
            self.ray.shutdown()

    def _run(self, fn, specs, sweep):
        from ray.exceptions import RayError, RayTaskError

        ray = self.ray
        queue = deque((i, 1) for i in range(len(specs)))
        pending = {}
        # Tasks in flight: enough to keep every CPU of the cluster busy; the others wait
        # here, so a run directory is read (and sent) only when its turn comes.
        in_flight = max(4, 2 * int(ray.cluster_resources().get("CPU", 1)))

        def submit(i, attempt):
            spec = specs[i]
            run = pack(spec["path"])
            inputs = {k: p for k, p in ((k, pack(v, skip_episodes=True))
                                        for k, v in (spec.get("inputs") or {}).items()) if p}
            ref = self.remote.remote(fn, spec, run, inputs)
            pending[ref] = (i, attempt, run["stat"] if run else None)

        try:
            while queue or pending:
                while queue and len(pending) < in_flight:
                    submit(*queue.popleft())
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=_POLL_S)
                for ref in ready:
                    i, attempt, stat = pending.pop(ref)
                    try:
                        out = ray.get(ref)
                        install(Path(specs[i]["path"]), out["tree"], stat)
                    except RayTaskError as e:
                        cause = getattr(e, "cause", None)
                        error = describe(cause) if isinstance(cause, BaseException) else \
                            str(e).strip().splitlines()[-1]
                    except RayError as e:  # a dead worker or node, a lost object
                        lines = str(e).strip().splitlines()
                        first = lines[0].split(". ")[0] if lines else ""
                        error = f"{type(e).__name__}: {first}"
                    except (OSError, InstallError) as e:
                        error = f"could not put its files into {specs[i]['path']}: {e}"
                    else:
                        sweep.done(i, out["result"])
                        continue
                    if sweep.failed(i, attempt, error):
                        queue.append((i, attempt + 1))
        except BaseException:
            # Ctrl-C (or a bug here): the cluster stops these tasks (a KeyboardInterrupt
            # in each, so they remove their temporary folders); wait a moment for that.
            refs = list(pending)
            with contextlib.suppress(Exception):
                for ref in refs:
                    ray.cancel(ref)
                ray.wait(refs, num_returns=len(refs), timeout=5.0)
            raise


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """A HOST:PORT nobody listens on makes ray.init retry for minutes: say so at once."""
    import socket

    if address == "auto" or "://" in address or address.count(":") != 1:
        return
    host, port = address.rsplit(":", 1)
    if not port.isdigit():
        raise ExecutorError(f"--address {address}: expected HOST:PORT (e.g. 10.0.0.1:6379)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise ExecutorError(f"--address {address}: no Ray cluster answers there "
                            f"({e.strerror or e}); `ray start --head` prints the address "
                            f"to use") from None


def _ray_task(fn, spec, run, inputs):
    """On a Ray worker: the task in a temporary folder; returns its result and files."""
    for k in BLAS_VARS:
        os.environ.setdefault(k, "1")
    _sweep_dead_workers_folders()
    tmp = Path(tempfile.mkdtemp(prefix=f"{_folder_prefix()}{os.getpid()}-"))
    try:
        path = tmp / "run"
        if run is not None:
            unpack(run, path)
        local = {"path": str(path), "inputs": {}}
        for key, packed in inputs.items():
            dest = tmp / "inputs" / key
            local["inputs"][key] = str(unpack(packed, dest))
        result = _call(fn, spec, local)
        return {"result": result, "tree": tree(path, run)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _folder_prefix() -> str:
    """qoselm-ray-HOST-: a worker's temporary folder is qoselm-ray-HOST-PID-random."""
    import socket

    return f"qoselm-ray-{hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]}-"


def _sweep_dead_workers_folders():
    """Remove the temporary folders of this node's workers that were killed mid-task: only
    real directories of this user with a worker's name whose process is gone (a link, a
    file or another user's folder of that name in a shared /tmp is left alone)."""
    prefix = _folder_prefix()
    for d in Path(tempfile.gettempdir()).glob(prefix + "*-*"):
        pid = d.name[len(prefix):].split("-")[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            st = d.lstat()
        except OSError:
            continue
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(d, ignore_errors=True)
        except OSError:  # alive (another user's process)
            pass
