"""MuJoCo's interactive viewer on an arena, with a trained agent driving (`qoselm-mj view`).

    qoselm-mj view paper_fig7                        # the arena and the robot
    qoselm-mj view --run runs/q-oselm_paper_fig7_s0  # the run's agent drives, in real time
    qoselm-mj view paper_pso14 --run RUN --episodes 3 --speed 2

Without a run: `mujoco.viewer.launch`, MuJoCo's full interactive viewer on the task's
model (run / pause, the two wheel servos under "Control", perturbations with the mouse;
"Reload" reads the scenario file again).
With a run: `mujoco.viewer.launch_passive` on the task itself (the same dm_control
environment as `train` and `evaluate`): the agent saved in the run's checkpoint drives
greedy episodes, one after another, shown as the physics integrates (paced to `speed`
x real time, the picture updated up to 30 times a second), with the shortest path
(blue) and the route so far (red) drawn into the viewer's scene; after each episode one
line on stdout (outcome, steps, return, path length).  Close the window (or Ctrl-C) to
stop, or give --episodes / --seconds.

The viewer needs a display (X11; `xvfb-run qoselm-mj view ...` works without a screen).
For pictures without one use `qoselm-mj render`.  The camera starts over the arena
(export.frame_model); drag to turn it, scroll to zoom, double-click to select a body.
"""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np

from .gl import RenderError

MAX_FPS = 30.0  # viewer updates a second at most (the physics keeps real time between)
HOLD_S = 1.0  # wall seconds the end of an episode stays on screen


class _Stop(Exception):
    """The window was closed or the time given is up."""


def _check_display() -> None:
    """A one-line error instead of a viewer thread that never opens a window."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise RenderError("view needs a display and DISPLAY is not set (run it under "
                          "xvfb-run, or use qoselm-mj render for videos off-screen)")
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import glfw

        ok = glfw.init()
    if not ok:
        said = "; ".join(" ".join(str(w.message).split()) for w in caught) or "glfw.init failed"
        raise RenderError(f"view cannot open a window: {said}")


class _Pacer:
    """Stands in for physics.step while the agent drives: steps one physics step at a
    time (the same sequence of mj_step2 / mj_step1 calls as one physics.step(n) of
    dm_control's legacy stepping), keeps the simulation at `speed` x real time and
    updates the viewer at most MAX_FPS times a second (and at the end of each control
    step)."""

    def __init__(self, viewer, physics, scenario, speed: float, deadline: float | None):
        from .frame import PATH_RGBA, TRAIL_RGBA, Polyline

        self.viewer, self.physics, self.speed, self.deadline = viewer, physics, speed, deadline
        self._step = physics.step  # the bound method of the class
        self.dt = float(physics.model.opt.timestep)
        self.trail: list = []
        self._line = lambda pts, rgba, w, z: Polyline(np.asarray(pts), rgba, w, z, "flat")
        self._path = (scenario.shortest.waypoints if scenario.shortest is not None else None,
                      PATH_RGBA)
        self._trail_rgba = TRAIL_RGBA
        self.clock = None

    def start_episode(self) -> None:
        """Before run_episode (whose env.reset puts the robot at the start)."""
        self.trail = []
        self.clock = (time.perf_counter(), 0.0)
        self.next_picture = 0.0

    def __call__(self, nstep: int = 1) -> None:
        start, sim = self.clock
        for i in range(int(nstep)):
            self._step(1)
            sim += self.dt
            now = time.perf_counter()
            if now >= self.next_picture or i + 1 == nstep:
                self.trail.append(self.physics._pose()[:2])
                self.show()
                self.next_picture = now + 1.0 / MAX_FPS
            self._wait(start + sim / self.speed)
        self.clock = (start, sim)

    def hold(self, seconds: float) -> None:
        self._wait(time.perf_counter() + seconds, sync=True)

    def _wait(self, until: float, sync: bool = False) -> None:
        while True:
            if not self.viewer.is_running():
                raise _Stop
            if self.deadline is not None and time.perf_counter() >= self.deadline:
                raise _Stop
            left = until - time.perf_counter()
            if left <= 0:
                return
            time.sleep(min(left, 0.02))
            if sync:
                self.viewer.sync()

    def show(self) -> None:
        from .frame import add_polyline

        v = self.viewer
        with v.lock():
            scn = v.user_scn
            scn.ngeom = 0
            path, rgba = self._path
            if path is not None and len(path) > 1:
                add_polyline(scn, self._line(path, rgba, 0.05, 0.006))
            if len(self.trail) > 1:
                add_polyline(scn, self._line(self.trail, self._trail_rgba, 0.06, 0.009))
        v.sync()


def view(scenario=None, run=None, episodes: int | None = None, seconds: float | None = None,
         speed: float = 1.0, ui: bool = False, out=None) -> int:
    """Open the viewer (see the module docstring); returns the number of finished
    episodes (with a run).  out: where the per-episode lines go (default stdout)."""
    from ..world.export import frame_model
    from ..world.scenario import load_scenario

    out = out or sys.stdout
    if run is None:
        if scenario is None:
            raise RenderError("view: give a SCENARIO, or --run RUN")
        if episodes is not None or seconds is not None:
            raise RenderError("view: --episodes and --seconds need --run (without a run the "
                              "viewer runs until its window is closed)")
        path = load_scenario(scenario).path  # a bad scenario fails here, in one line
        _check_display()
        import mujoco
        import mujoco.viewer

        from ..world.task import build_model

        def loader():  # also the viewer's "Reload": picks up edits of the scenario file
            sc = load_scenario(path)
            m = build_model(sc)
            frame_model(m, sc.bounds)
            # (model, data, file name): with a file name the viewer also lays out its
            # picture right under Xvfb, where a bare (model, data) came out cropped.
            return m, mujoco.MjData(m), str(path)

        mujoco.viewer.launch(loader=loader)
        return 0
    return _drive(scenario, run, episodes, seconds, speed, ui, out, load_scenario, frame_model)


def _drive(scenario, run, episodes, seconds, speed, ui, out, load_scenario, frame_model) -> int:
    from ..training.evaluate import SavedAgent

    saved = SavedAgent(run)
    sc = load_scenario(scenario) if scenario is not None else saved.scenario
    _check_display()
    import mujoco.viewer

    done = 0
    env = saved.env(sc)
    physics = env.physics
    m, d = physics.model.ptr, physics.data.ptr
    frame_model(m, sc.bounds)
    deadline = None if seconds is None else time.perf_counter() + seconds
    before = set(threading.enumerate())
    with mujoco.viewer.launch_passive(m, d, show_left_ui=ui, show_right_ui=ui) as v:
        ui_threads = [t for t in threading.enumerate() if t not in before]
        pacer = _Pacer(v, physics, sc, speed, deadline)
        physics.step = pacer  # an instance attribute: env.step's physics.step(n)
        try:
            while episodes is None or done < episodes:
                pacer.start_episode()
                ro = saved.rollout(env)
                done += 1
                length = ro.path_length()
                print(f"episode {done}: {ro.outcome}, {ro.steps} steps, return "
                      f"{ro.total_reward:+.1f}, path {length:.2f} m (shortest "
                      f"{sc.shortest.length:.2f} m)", file=out, flush=True)
                pacer.clock = None  # between episodes: nothing unfinished
                pacer.hold(HOLD_S)
        except _Stop:
            if pacer.clock is not None and (episodes is None or done < episodes):
                why = ("--seconds reached" if deadline is not None
                       and time.perf_counter() >= deadline else "window closed")
                print(f"episode {done + 1}: stopped unfinished ({why}) after "
                      f"{pacer.clock[1]:.1f} s of the episode (simulated)", file=out,
                      flush=True)
        finally:
            del physics.step
    # close() only asks the viewer's thread to stop: let it take its window down
    # before the interpreter exits (an X error and a hang otherwise).
    for t in ui_threads:
        t.join(timeout=10)
    return done


# ------------------------------------------------------------------------------ CLI

def _cmd_view(args):
    view(args.scenario, args.run, args.episodes, args.seconds, args.speed, args.ui)
    return 0


def register_cli(sub, parser_class):
    from .. import argtypes

    pos_int = argtypes.integer(1)
    positive = argtypes.number(0.0, lo_open=True)
    p = sub.add_parser(
        "view", help="MuJoCo's interactive viewer on an arena; with --run the agent drives",
        description="Open MuJoCo's interactive viewer (mujoco.viewer) on a scenario with the "
                    "robot.  With --run, the agent saved in that run drives greedy episodes "
                    "in real time, with the shortest path (blue) and its route (red).  Needs "
                    "a display (xvfb-run works).")
    p.add_argument("scenario", nargs="?",
                   help="shipped scenario name or MJCF file (default: the run's scenario)")
    p.add_argument("--run", help="run directory whose trained agent drives (default: none: "
                                 "the plain interactive viewer)")
    p.add_argument("--episodes", type=pos_int,
                   help="stop after this many episodes (default: until the window is closed)")
    p.add_argument("--seconds", type=positive,
                   help="close after this many wall seconds (default: until the window is "
                        "closed)")
    p.add_argument("--speed", type=positive, default=1.0,
                   help="simulated seconds per wall second")
    p.add_argument("--ui", action="store_true",
                   help="show the viewer's side panels with --run (hidden by default)")
    p.set_defaults(func=_cmd_view)
