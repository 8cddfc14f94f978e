"""A run's saved agent driving the studio's edited arena greedily, off the server's loop.

One rollout runs at a time on the driver's own thread; a request that arrives while one
runs waits, and a newer request replaces a waiting one (its answer says "superseded"), so
the page gets the agent's path of the newest arena and a long rollout never holds up the
shortest path or a save.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future

import numpy as np

from ..training.evaluate import SavedAgent
from ..world.scenario import ScenarioError, load_scenario
from .document import Document, scratch_file

# Points of the driven path sent to the page (the episode is subsampled beyond this).
MAX_POINTS = 2000


class AgentDriver:
    """The saved agent of `run` (a run directory), rolled out on edited arenas."""

    def __init__(self, run):
        self.saved = SavedAgent(run)
        self.run = str(self.saved.run.path)
        self.algo = self.saved.cfg["algo"]
        self._cv = threading.Condition()
        self._pending = None  # (version, data, document, future)
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="studio-agent", daemon=True)
        self._thread.start()

    def submit(self, version: int, data: bytes, doc: Document) -> Future:
        """Roll out on the arena `data` (the edited file's bytes) when the driver is free."""
        fut: Future = Future()
        with self._cv:
            if self._closed:
                fut.set_result({"version": version, "error": "the studio is stopping"})
                return fut
            if self._pending is not None:
                old = self._pending
                old[3].set_result({"version": old[0], "superseded": True})
            self._pending = (version, data, doc, fut)
            self._cv.notify()
        return fut

    def close(self):
        with self._cv:
            self._closed = True
            if self._pending is not None:
                self._pending[3].set_result({"version": self._pending[0], "superseded": True})
                self._pending = None
            self._cv.notify()

    def _loop(self):
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                version, data, doc, fut = self._pending
                self._pending = None
            try:
                res = self._rollout(version, data, doc)
            except Exception as e:  # noqa: BLE001 - reported on the page, one line
                res = {"version": version,
                       "error": f"the agent could not drive this arena: "
                                f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"}
            fut.set_result(res)

    def _rollout(self, version: int, data: bytes, doc: Document) -> dict:
        t0 = time.perf_counter()
        with scratch_file(doc.path, data) as tmp:  # the task compiles the file itself
            try:
                sc = load_scenario(tmp, name=doc.path.stem)
            except ScenarioError as e:
                msg = " ".join(str(e).replace(str(tmp), str(doc.path)).split())
                return {"version": version, "error": f"not driven: {msg}"}
            env = self.saved.env(sc)
        ro = self.saved.rollout(env)
        pose = np.asarray(ro.pose, float)[:, :2]
        step = max(1, -(-len(pose) // MAX_POINTS))
        pts = np.concatenate([pose[::step], pose[-1:]]) if len(pose) else pose
        length = ro.path_length()
        shortest = sc.shortest.length if sc.shortest is not None else None
        return {"version": version, "outcome": ro.outcome, "steps": ro.steps,
                "length": length, "points": pts.round(4).tolist(),
                "path_error": (length / shortest - 1.0) if ro.outcome == "success"
                and shortest else None,
                "seconds": time.perf_counter() - t0}
