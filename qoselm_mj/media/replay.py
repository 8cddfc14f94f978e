"""Replays of the episodes of a run directory, and stills of all their paths.

A replay sets the stored MuJoCo states (qpos/qvel, one per control step) and renders
them: nothing is simulated again, so the video shows exactly what training recorded.  A
still draws every stored path over the arena, early episodes faint and later ones strong
(the paper's Figs. 9-12).  `--episode greedy` rolls out the saved agent now instead.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..training.evaluate import SavedAgent
from ..training.rollout import Rollout
from ..training.rundir import RunDir, RunError
from ..world.scenario import load_scenario
from .arena import (
    CHASE_OBSTACLE_RGBA,
    OBSTACLE_RGBA,
    arena_look,
    heading_arrow,
    robot_marker,
    scenario_overlay,
)
from .frame import (
    OVERLAY_Z,
    TRAIL_RGBA,
    VIDEO_SAMPLES,
    FrameRenderer,
    Overlay,
    Polyline,
    beam_segments,
)
from .gl import import_task

EPISODE_NAMES = ("first", "last", "best", "greedy")
KINDS = ("greedy", "train")
TRAIL_Z = OVERLAY_Z + 0.003  # the route is drawn above the shortest path


def parse_episode(text: str):
    """--episode value: a number >= 1 or one of EPISODE_NAMES (ValueError otherwise)."""
    t = str(text).strip().lower()
    if t in EPISODE_NAMES:
        return t
    try:
        n = int(t)
    except ValueError:
        raise ValueError(f"episode must be a number or one of {', '.join(EPISODE_NAMES)}, "
                         f"got {text!r}") from None
    if n < 1:
        raise ValueError(f"episode numbers start at 1, got {text!r}")
    return n


def simplify(points: np.ndarray, tol: float) -> np.ndarray:
    """Indices of a Ramer-Douglas-Peucker simplification of a 2D polyline (first and last
    kept; every dropped point lies within `tol` of the simplified line)."""
    pts = np.asarray(points, float)[:, :2]
    n = len(pts)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = pts[i], pts[j]
        seg = pts[i + 1:j] - a
        d = b - a
        L = np.hypot(*d)
        if L < 1e-12:
            dist = np.hypot(seg[:, 0], seg[:, 1])
        else:
            dist = np.abs(seg[:, 0] * d[1] - seg[:, 1] * d[0]) / L
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = i + 1 + k
            keep[m] = True
            stack.append((i, m))
            stack.append((m, j))
    return np.flatnonzero(keep)



def _smoothed_yaw(yaw: np.ndarray, alpha: float = 0.25) -> np.ndarray:
    """Exponentially smoothed, unwrapped heading (a steadier chase camera)."""
    y = np.unwrap(np.asarray(yaw, float))
    out = np.empty_like(y)
    acc = y[0] if len(y) else 0.0
    for i, v in enumerate(y):
        acc += alpha * (v - acc)
        out[i] = acc
    return out


class RunRenderer:
    """Renders the episodes of one run directory: replays of the stored MuJoCo states
    (qpos/qvel set, mj_forward, render: nothing is simulated again) and path stills.

    One GL context per instance, created on first use; use one instance per process.
    """

    def __init__(self, run, size=(640, 480), samples: int | None = VIDEO_SAMPLES, *,
                 cfg: dict | None = None, scenario=None):
        """run: a run directory (path or RunDir); or None with cfg ({"scenario": ...,
        "env": {...}} as in config.toml) to replay episodes that are not in a run."""
        if run is None:
            if cfg is None:
                raise ValueError("RunRenderer needs a run directory or a cfg")
            self.run = None
        else:
            self.run = run if isinstance(run, RunDir) else RunDir(run)
        self.cfg = cfg if cfg is not None else self.run.load_config()
        self.size = tuple(size)
        self.samples = samples
        self._scenario = scenario
        self._model = None
        self._fr = None
        self._rows = None
        self._floor = []

    # -- lazily built pieces ------------------------------------------------------------------

    @property
    def scenario(self):
        """The run's own copy of its scenario (checked against its sha256); for a run
        from before runs kept their scenario, the configuration's scenario."""
        if self._scenario is None:
            if self.run is not None:
                self._scenario = self.run.load_scenario(fallback=self.cfg["scenario"])
            else:
                self._scenario = load_scenario(self.cfg["scenario"])
        return self._scenario

    @property
    def random_arenas(self) -> bool:
        return self.run is not None and self.cfg.get("train", {}).get("random_obstacles", 0) > 0

    def use_scenario(self, scenario) -> None:
        """Replay over another arena (a random-arena run's episode): a new model."""
        if self._scenario is not None and scenario.path == self._scenario.path:
            return
        self.close()
        self._scenario = scenario
        self._model = None

    @property
    def model(self) -> mujoco.MjModel:
        if self._model is None:
            build_model = import_task().build_model
            e = self.cfg["env"]
            m = build_model(self.scenario, e["n_beams"], e["fov"], e["cutoff"])
            self._floor = arena_look(m, self.scenario)
            self._model = m
        return self._model

    @property
    def renderer(self) -> FrameRenderer:
        if self._fr is None:
            self._fr = FrameRenderer(self.model, *self.size, samples=self.samples)
            self._fr.frame_arena(self.scenario.bounds)
        return self._fr

    @property
    def rows(self) -> list:
        if self._rows is None:
            self._rows = self.run.read_metrics()
        return self._rows

    @property
    def control_timestep(self) -> float:
        return float(self.cfg["env"]["control_timestep"])

    def close(self):
        if self._fr is not None:
            self._fr.close()
            self._fr = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- episodes -----------------------------------------------------------------------------

    def stored_episodes(self) -> list[int]:
        return self.run.stored_episodes()

    def default_kind(self) -> str:
        return "greedy" if self.cfg.get("train", {}).get("greedy_eval", True) else "train"

    def resolve(self, which="best", kind: str | None = None) -> tuple[int, str]:
        """(episode number, kind) for --episode N|first|last|best.

        best: among the stored episodes whose rollout of that kind reached the goal, the
        one with the shortest path; if none did, the one with the highest return (the
        earliest on ties)."""
        kind = kind or self.default_kind()
        stored = self.stored_episodes()
        if not stored:
            raise RunError(f"{self.run.path}: no stored episodes (episodes/*.npz; was "
                           f"train.save_trajectories off?)")
        rows = self.rows
        if which == "first":
            return stored[0], kind
        if which == "last":
            return stored[-1], kind
        if which == "best":
            p = "greedy_" if kind == "greedy" else ""
            have = set(stored)
            cand = [r for r in rows if r.get("episode") in have]
            if not cand:
                raise RunError(f"{self.run.path}: metrics.csv lists none of the stored "
                               f"episodes")
            ok = [r for r in cand if r.get(f"{p}success")]
            if ok:
                best = min(ok, key=lambda r: (r[f"{p}path_length"], r["episode"]))
            else:
                best = min(cand, key=lambda r: (-(r.get(f"{p}return") or -np.inf),
                                                r["episode"]))
            return int(best["episode"]), kind
        n = int(which)
        if n < 1 or n > len(rows):
            raise RunError(f"{self.run.path}: episode {n} out of range 1..{len(rows)}")
        if n not in stored:
            raise RunError(f"{self.run.path}: no trajectory stored for episode {n}")
        return n, kind

    def episode(self, which="best", kind: str | None = None) -> Rollout:
        """Load a stored episode (or roll out the saved agent greedily for 'greedy')."""
        if which == "greedy":
            return self.rollout()
        n, kind = self.resolve(which, kind)
        z = self.run.load_episode(n)
        if self.random_arenas:  # each episode drove in its own arena
            self.use_scenario(self.run.load_arena(n))
        if f"{kind}_qpos" not in z:
            raise RunError(f"{self.run.path}: episode {n} has no {kind} rollout stored")
        ep = Rollout.from_arrays(z, f"{kind}_", number=n, kind=kind)
        self._check(ep)
        return ep

    def rollout(self) -> Rollout:
        """A greedy episode of the agent saved in the checkpoint (simulated now)."""
        saved = SavedAgent(self.run)
        ro = saved.rollout(saved.env(self.scenario))
        ep = Rollout.from_arrays(ro.arrays(), kind="greedy")
        self._check(ep)
        return ep

    def _check(self, ep: Rollout):
        m = self.model
        T = len(ep.reward)
        if ep.qpos.ndim != 2 or ep.qpos.shape[1] != m.nq or ep.qvel.shape[1] != m.nv:
            raise RunError(f"{self.run.path}: {ep.title} was recorded with another model "
                           f"(qpos width {ep.qpos.shape[-1]}, model nq {m.nq})")
        if len(ep.qpos) != T + 1 or len(ep.qvel) != T + 1 or len(ep.pose) != T + 1:
            raise RunError(f"{self.run.path}: {ep.title}: inconsistent array lengths")

    # -- frames -------------------------------------------------------------------------------

    def base_overlay(self) -> Overlay:
        ov = scenario_overlay(self.scenario, 0.05, "flat", 0.1)
        self.model  # noqa: B018  (builds the floor checker)
        ov.boxes = list(self._floor)
        return ov

    def frames(self, ep: Rollout, camera: str = "top", beams: bool = False,
               text: bool = True, hold: int = 0):
        """Yield one frame per stored state (T+1), then `hold` copies of the last."""
        fr = self.renderer
        m = self.model
        d = mujoco.MjData(m)
        base = self.base_overlay()
        T = ep.steps
        ret = np.concatenate([[0.0], np.cumsum(ep.reward)])
        keep = simplify(ep.pose, 0.01)  # the trail, within 1 cm, with far fewer segments
        yaw = _smoothed_yaw(ep.pose[:, 2]) if camera == "chase" else None
        if camera == "chase":  # seen from the side, OBSTACLE_RGBA boxes were near-black
            yield from self._with_colours(m, OBSTACLE_RGBA, CHASE_OBSTACLE_RGBA, self._frames(
                ep, camera, beams, text, hold, fr, m, d, base, T, ret, keep, yaw))
        else:
            yield from self._frames(ep, camera, beams, text, hold, fr, m, d, base, T, ret,
                                    keep, yaw)

    @staticmethod
    def _with_colours(m, old_rgba, new_rgba, frames):
        """Geoms coloured old_rgba drawn as new_rgba while `frames` runs."""
        ids = np.flatnonzero(np.all(np.isclose(m.geom_rgba, old_rgba), axis=1))
        m.geom_rgba[ids] = new_rgba
        try:
            yield from frames
        finally:
            m.geom_rgba[ids] = old_rgba

    def _frames(self, ep, camera, beams, text, hold, fr, m, d, base, T, ret, keep, yaw):
        frame = None
        for t in range(T + 1):
            d.qpos[:] = ep.qpos[t]
            d.qvel[:] = ep.qvel[t]
            mujoco.mj_forward(m, d)
            idx = keep[keep < t]
            trail = np.vstack([ep.pose[idx, :2], ep.pose[t:t + 1, :2]])
            lines = base.lines + [Polyline(trail, TRAIL_RGBA, 0.06, TRAIL_Z, "flat")]
            if beams:  # flat strips, wide enough to see from above without anti-aliasing
                bw = 0.045 if camera == "top" else 0.012  # about 2 px at 640x480
                lines += [Polyline(np.array([a, b]), rgba, bw, style="flat")
                          for a, b, rgba in beam_segments(m, d)]
            discs = base.discs
            if camera == "top":
                lines = lines + heading_arrow(ep.pose[t], self.scenario.bounds)
                discs = discs + robot_marker(ep.pose[t], self.scenario.bounds)
            ov = Overlay(lines=lines, discs=discs, boxes=base.boxes)
            if text:
                status = ep.outcome if t == T else "running"
                ov.text = (f"{ep.title} | step {t}/{T} | return {ret[t]:+.1f} | {status}")
            if yaw is not None:
                fr.track((ep.pose[t, 0], ep.pose[t, 1], yaw[t]))
            frame = fr.render(d, camera, ov)
            yield frame
        for _ in range(hold):
            yield frame

    def video(self, ep: Rollout, out, fps: float | None = None, camera: str = "top",
              beams: bool = False, hold_s: float = 1.0, text: bool = True) -> dict:
        from .video import write_video

        fps = fps or 1.0 / self.control_timestep
        hold = int(round(hold_s * fps))
        n = write_video(out, self.frames(ep, camera, beams, text, hold), fps)
        return {"path": str(out), "frames": n, "fps": fps, "size": self.size,
                "episode": ep.number, "kind": ep.kind, "outcome": ep.outcome,
                "steps": ep.steps}

    def still(self, kind: str | None = None, max_paths: int = 120,
              text: bool = True) -> np.ndarray:
        """All stored paths of one kind over the arena, early ones faint and later ones
        strong, with the shortest path on top (the paper's Figs. 9-12)."""
        kind = kind or self.default_kind()
        stored = self.stored_episodes()
        if not stored:
            raise RunError(f"{self.run.path}: no stored episodes (episodes/*.npz)")
        if len(stored) > max_paths:  # evenly spaced episodes, always the last one
            idx = np.unique(np.linspace(0, len(stored) - 1, max_paths).round().astype(int))
            stored = [stored[i] for i in idx]
        paths = []
        for n in stored:
            z = self.run.load_episode(n)
            if f"{kind}_pose" in z:
                paths.append((n, z[f"{kind}_pose"][:, :2]))
        if not paths:
            raise RunError(f"{self.run.path}: no {kind} rollouts stored")
        if self.random_arenas:  # paths of many arenas: drawn over the last one's
            self.use_scenario(self.run.load_arena(paths[-1][0]))
        fr = self.renderer
        m = self.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)  # the robot at the start
        ov = Overlay()
        k = len(paths)
        budget = max(8, (fr._r.scene.maxgeom - 200) // k)
        dz = min(0.0005, 0.03 / k)
        for i, (_, pts) in enumerate(paths):
            w = 1.0 if k == 1 else i / (k - 1)
            strength = 0.3 + 0.7 * w ** 1.5
            rgba = tuple(float(c) for c in
                         np.array(TRAIL_RGBA[:3]) * strength + np.ones(3) * (1 - strength)) + (1.0,)
            keep = simplify(pts, 0.01)
            if len(keep) > budget:
                keep = keep[np.unique(np.linspace(0, len(keep) - 1, budget).round().astype(int))]
            ov.lines.append(Polyline(pts[keep], rgba, 0.04, TRAIL_Z + i * dz, "flat"))
        base = self.base_overlay()
        for line in base.lines:
            line.z = TRAIL_Z + k * dz + 0.002
            ov.lines.append(line)
        ov.discs = base.discs
        ov.boxes = base.boxes
        if text:
            sc = self.scenario
            first, last = paths[0][0], paths[-1][0]
            name = f"{sc.name} (arena of episode {last})" if self.random_arenas else sc.name
            ov.text = (f"{self.cfg.get('algo')} {name} seed {self.cfg.get('seed')}: {kind} "
                       f"paths of episodes {first}-{last} (faint = early), blue = shortest "
                       f"{sc.shortest.length:.2f} m")
        return fr.render(d, "top", ov)
