"""Off-screen rendering of arenas and robot episodes (EGL; CPU-only through Mesa works).

`qoselm_mj/__init__.py` sets MUJOCO_GL=egl before mujoco is imported unless the user chose
a backend.  One `FrameRenderer` owns one GL context; use one per process (mixing renderers
in a process has given black frames).  Shadows and reflections are off for speed.

Overlays are drawn into the 3D scene (so they follow the camera): polylines as thin flat
capsules just above the floor (the robot's trail, the planner's shortest path), discs for
markers, and rangefinder beams; a text line is drawn on the image afterwards.
"""

from __future__ import annotations

import functools
import os
import re
import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np

TRAIL_RGBA = (0.95, 0.15, 0.1, 1.0)  # red, like the paper's robot route
PATH_RGBA = (0.1, 0.35, 0.95, 1.0)  # blue, like the paper's "better path"
BEAM_RGBA = (0.55, 0.05, 0.75, 0.9)  # purple: stands out on the light floor and grey boxes
OVERLAY_Z = 0.006


class RenderError(RuntimeError):
    """Rendering is impossible here (one-line message naming the GL backend)."""


@dataclass
class Polyline:
    points: np.ndarray  # (K, 2) or (K, 3)
    rgba: tuple = TRAIL_RGBA
    width: float = 0.03  # metres
    z: float = OVERLAY_Z
    style: str = "capsule"  # or "flat": unlit-looking flat strips, ~6x cheaper to render


@dataclass
class Overlay:
    lines: list = field(default_factory=list)
    discs: list = field(default_factory=list)  # (xy, radius, rgba)
    beams: list = field(default_factory=list)  # (origin xyz, end xyz, rgba)
    text: str | None = None
    boxes: list = field(default_factory=list)  # matte (centre xyz, half xyz, yaw, rgba)


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' -> (W, H), both positive multiples of 16 (ValueError with a reason)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size must look like 640x480, got {text!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096) or w % 16 or h % 16:
        raise ValueError(f"size must be WxH with W and H multiples of 16 in 16..4096, "
                         f"got {text!r}")
    return w, h


class FrameRenderer:
    """Renders frames of one MjModel from a named camera, with overlays."""

    def __init__(self, model: mujoco.MjModel, width: int = 640, height: int = 480,
                 max_geom: int = 20000, samples: int | None = None):
        """samples: multisampling (anti-aliasing) samples, None keeps the model's (4 by
        default); 0 renders about twice as fast on llvmpipe, with jagged edges."""
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        if samples is not None:
            model.vis.quality.offsamples = int(samples)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                self._r = mujoco.Renderer(model, height, width, max_geom=max_geom)
            except Exception as e:  # context creation fails in backend-specific ways
                raise _gl_error("cannot create an OpenGL context", e,
                                _DEFERRED_WARNINGS + list(caught)) from None
        for w in _DEFERRED_WARNINGS + list(caught):  # it worked: pass on the warnings
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        _DEFERRED_WARNINGS.clear()
        self.model = model
        self.width, self.height = width, height
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[4] = 0  # rangefinder sites
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0  # beams are an overlay
        self._top = None
        self._chase = None
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0

    def close(self):
        if self._r is not None:
            self._r.close()
            self._r = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def frame_arena(self, bounds, pad: float = 0.3) -> None:
        """Make camera "top" a straight-down view that fits `bounds` in this frame size."""
        xmin, ymin, xmax, ymax = bounds
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0]
        cam.elevation = -90.0
        cam.azimuth = 90.0
        t = np.tan(np.radians(self.model.vis.global_.fovy) / 2)
        aspect = self.width / self.height
        cam.distance = max(((ymax - ymin) / 2 + pad) / t, ((xmax - xmin) / 2 + pad) / (aspect * t))
        self._top = cam

    def track(self, pose, distance: float = 2.6, elevation: float = -28.0,
              lookahead: float = 0.6) -> None:
        """Make camera "chase" a free camera behind a robot at pose (x, y, yaw), looking
        along its heading (call once per frame; smooth the yaw for a steady picture)."""
        x, y, yaw = (float(v) for v in pose[:3])
        cam = self._chase
        if cam is None:
            cam = self._chase = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [x + lookahead * np.cos(yaw), y + lookahead * np.sin(yaw), 0.15]
        cam.azimuth = float(np.degrees(yaw))
        cam.elevation = float(elevation)
        cam.distance = float(distance)

    def project(self, points) -> np.ndarray:
        """Pixel coordinates (column, row; row 0 at the top) of world points (K, 2 or 3;
        z = 0 if 2) as seen by the camera of the last `render` call."""
        pts = np.atleast_2d(np.asarray(points, float))
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.zeros(len(pts))])
        s = self._r.scene
        cam = mujoco.mjv_averageCamera(s.camera[0], s.camera[1])
        fwd = np.asarray(cam.forward, float)
        up = np.asarray(cam.up, float)
        right = np.cross(fwd, up)
        v = pts - np.asarray(cam.pos, float)
        xc, yc, zc = v @ right, v @ up, v @ fwd
        bottom, top = cam.frustum_bottom, cam.frustum_top
        half = cam.frustum_width or 0.5 * self.width / self.height * (top - bottom)
        left = cam.frustum_center - half
        if cam.orthographic:
            xn, yn = xc, yc
        else:
            xn, yn = xc * cam.frustum_near / zc, yc * cam.frustum_near / zc
        col = (xn - left) / (2 * half) * self.width
        row = (top - yn) / (top - bottom) * self.height
        return np.column_stack([col, row])

    def render(self, data: mujoco.MjData, camera: str = "top",
               overlay: Overlay | None = None) -> np.ndarray:
        """One RGB frame (H, W, 3) uint8."""
        r = self._r
        if camera == "top" and self._top is not None:
            cam = self._top
        elif camera == "chase" and self._chase is not None:
            cam = self._chase
        else:
            cam = camera
        r.update_scene(data, camera=cam, scene_option=self._opt)
        if overlay is not None:
            for centre, half, yaw, rgba in overlay.boxes:
                _add_box(r.scene, centre, half, yaw, rgba)
            for line in overlay.lines:
                _add_polyline(r.scene, line)
            for xy, radius, rgba in overlay.discs:
                _add_disc(r.scene, xy, radius, rgba)
            for a, b, rgba in overlay.beams:
                _add_segment(r.scene, np.asarray(a), np.asarray(b), 0.006, rgba,
                             mujoco.mjtGeom.mjGEOM_CAPSULE)
        img = r.render()
        if overlay is not None and overlay.text:
            img = draw_text(img, overlay.text)
        return img


def _add_segment(scene, a, b, width, rgba, gtype=mujoco.mjtGeom.mjGEOM_CAPSULE):
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, gtype, np.zeros(3), np.zeros(3), np.zeros(9),
                        np.asarray(rgba, np.float32))
    mujoco.mjv_connector(g, gtype, width, np.asarray(a, float), np.asarray(b, float))
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scene.ngeom += 1


def _add_polyline(scene, line: Polyline):
    pts = np.asarray(line.points, float)
    if len(pts) < 2:
        return
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.full(len(pts), line.z)])
    # Keep the number of scene geoms bounded for long trails.
    budget = max(2, (scene.maxgeom - scene.ngeom) // 2)
    if len(pts) > budget:
        idx = np.unique(np.linspace(0, len(pts) - 1, budget).round().astype(int))
        pts = pts[idx]
    if line.style == "flat":
        for a, b in zip(pts[:-1], pts[1:]):
            _add_flat_segment(scene, a, b, line.width, line.rgba)
        return
    for a, b in zip(pts[:-1], pts[1:]):
        if np.allclose(a, b):
            continue
        _add_segment(scene, a, b, line.width / 2, line.rgba)


def _add_flat_segment(scene, a, b, width, rgba):
    """A thin horizontal box from a to b (extended by half the width at both ends so
    consecutive segments overlap at the joints), without specular highlights."""
    if scene.ngeom >= scene.maxgeom:
        return
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = float(np.hypot(dx, dy))
    if length < 1e-9:
        return
    c, s = dx / length, dy / length
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX,
                        np.array([length / 2 + width / 2, width / 2, 1e-5]),
                        (np.asarray(a, float) + np.asarray(b, float)) / 2,
                        np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]),
                        np.asarray(rgba, np.float32))
    g.specular = 0.0
    g.shininess = 0.0
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scene.ngeom += 1


def _add_box(scene, centre, half, yaw, rgba):
    if scene.ngeom >= scene.maxgeom:
        return
    c, s = np.cos(yaw), np.sin(yaw)
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX, np.asarray(half, float),
                        np.asarray(centre, float),
                        np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]),
                        np.asarray(rgba, np.float32))
    g.specular = 0.0
    g.shininess = 0.0
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scene.ngeom += 1


def _add_disc(scene, xy, radius, rgba):
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    # A flat ellipsoid, not a cylinder: mujoco 4 reads a decor cylinder's size as (radius,
    # half-height), so (r, r, h) became a drum r tall, drawn off-place from above.
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                        np.array([radius, radius, 0.002]),
                        np.array([xy[0], xy[1], OVERLAY_Z]), np.eye(3).ravel(),
                        np.asarray(rgba, np.float32))
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scene.ngeom += 1


def draw_text(img: np.ndarray, text: str) -> np.ndarray:
    """Draw a line of text in the top-left corner on a dark band (PIL's bitmap font)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    font = _font(max(12, img.shape[0] // 32))
    box = d.textbbox((6, 4), text, font=font)
    d.rectangle((0, 0, box[2] + 6, box[3] + 4), fill=(0, 0, 0))
    d.text((6, 4), text, fill=(255, 255, 255), font=font)
    return np.asarray(im)


@functools.lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # old Pillow
        return ImageFont.load_default()


def write_png(path, img: np.ndarray) -> None:
    """Write a PNG atomically (temporary file in the same directory, then rename)."""
    import imageio.v3 as iio

    from ..fileio import atomic_path

    with atomic_path(path) as tmp:
        iio.imwrite(tmp, img, extension=".png")


def scenario_overlay(scenario, plan=None) -> Overlay:
    """Start/goal markers and the shortest path of a scenario."""
    ov = Overlay()
    plan = plan if plan is not None else scenario.shortest
    if plan is not None and len(plan.waypoints) > 1:
        ov.lines.append(Polyline(plan.waypoints, PATH_RGBA, 0.04, OVERLAY_Z))
    ov.discs.append((scenario.goal, scenario.goal_radius, (0.1, 0.8, 0.2, 0.5)))
    ov.discs.append((scenario.start[:2], 0.08, (0.1, 0.3, 0.95, 1.0)))
    return ov


def preview_scenario(scenario, path, size=(640, 480)) -> None:
    """Top-down PNG of a scenario with the robot at the start and the shortest path, in
    the colours of the replays (arena_look)."""
    from pathlib import Path

    if Path(path).suffix.lower() != ".png":
        raise RenderError(f"{path}: a preview is a PNG image; name it .png")
    model = _task().build_model(scenario)
    floor = arena_look(model, scenario)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with FrameRenderer(model, *size, samples=STILL_SAMPLES) as fr:
        fr.frame_arena(scenario.bounds)
        ov = scenario_overlay(scenario)
        ov.boxes = floor
        ov.lines += heading_arrow(scenario.start, scenario.bounds)
        length = "unreachable" if scenario.shortest is None else f"{scenario.shortest.length:.2f} m"
        ov.text = f"{scenario.name}: {len(scenario.obstacles)} obstacles, shortest path {length}"
        img = fr.render(data, "top", ov)
    write_png(path, img)


# ------------------------------------------------------------------------------ run replays

EPISODE_NAMES = ("first", "last", "best", "greedy")
KINDS = ("greedy", "train")
OBSTACLE_RGBA = (0.30, 0.32, 0.36, 1.0)  # replays draw obstacles grey, so red is the route
WALL_RGBA = (0.16, 0.17, 0.20, 1.0)
FLOOR_RGBA = (0.92, 0.92, 0.90, 1.0)  # for a floor left at MuJoCo's default grey
ARROW_RGBA = (1.0, 1.0, 1.0, 1.0)  # the robot's heading, white on a dark outline
ARROW_OUTLINE_RGBA = (0.05, 0.05, 0.08, 1.0)
ARROW_Z = 0.2  # above the robot's mast
START_RGBA = (0.1, 0.3, 0.95, 1.0)
GOAL_RGBA = (0.1, 0.8, 0.2, 0.5)
NO_HIT_RGBA = (0.55, 0.05, 0.75, 0.3)  # a beam that hit nothing: the same purple, faint
TRAIL_Z = OVERLAY_Z + 0.003  # the route is drawn above the shortest path
VIDEO_SAMPLES = 0  # multisampling for videos: off renders ~2-3x faster on llvmpipe
STILL_SAMPLES = 4


@dataclass
class Episode:
    """One stored (or freshly rolled out) episode: MuJoCo states per control step."""

    label: str  # "12", "best", "greedy", ... (used in file names)
    number: int | None  # training episode number (None for a fresh greedy rollout)
    kind: str  # "greedy" or "train"
    pose: np.ndarray  # (T+1, 3)
    qpos: np.ndarray  # (T+1, nq)
    qvel: np.ndarray  # (T+1, nv)
    reward: np.ndarray  # (T,)
    outcome: str

    @property
    def steps(self) -> int:
        return len(self.reward)

    @property
    def title(self) -> str:
        if self.number is None:
            return f"{self.kind} rollout of the saved agent"
        return f"episode {self.number} {self.kind}"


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


def beam_segments(model: mujoco.MjModel, data: mujoco.MjData, hit_rgba=BEAM_RGBA,
                  miss_rgba=NO_HIT_RGBA) -> list:
    """Rangefinder beams as (origin, end, rgba) from data.sensordata (after mj_forward):
    each beam runs along its site's z axis to the reading, or to the cutoff on no hit."""
    out = []
    for i in np.flatnonzero(model.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER):
        sid = int(model.sensor_objid[i])
        origin = data.site_xpos[sid].copy()
        axis = data.site_xmat[sid].reshape(3, 3)[:, 2]
        dist = float(data.sensordata[model.sensor_adr[i]])
        if dist < 0:
            out.append((origin, origin + float(model.sensor_cutoff[i]) * axis, miss_rgba))
        else:
            out.append((origin, origin + dist * axis, hit_rgba))
    return out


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
        from ..training.rundir import RunDir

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
            from ..world.scenario import load_scenario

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
            build_model = _task().build_model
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
        d = self.run.episodes_dir
        if not d.is_dir():
            return []
        return sorted(int(p.stem) for p in d.glob("[0-9]*.npz") if p.stem.isdigit())

    def default_kind(self) -> str:
        return "greedy" if self.cfg.get("train", {}).get("greedy_eval", True) else "train"

    def resolve(self, which="best", kind: str | None = None) -> tuple[int, str]:
        """(episode number, kind) for --episode N|first|last|best.

        best: among the stored episodes whose rollout of that kind reached the goal, the
        one with the shortest path; if none did, the one with the highest return (the
        earliest on ties)."""
        from ..training.rundir import RunError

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

    def episode(self, which="best", kind: str | None = None) -> Episode:
        """Load a stored episode (or roll out the saved agent greedily for 'greedy')."""
        from ..training.rundir import RunError

        if which == "greedy":
            return self.rollout()
        n, kind = self.resolve(which, kind)
        z = self.run.load_episode(n)
        if self.random_arenas:  # each episode drove in its own arena
            self.use_scenario(self.run.load_arena(n))
        if f"{kind}_qpos" not in z:
            raise RunError(f"{self.run.path}: episode {n} has no {kind} rollout stored")
        ep = Episode(label=str(which), number=n, kind=kind, pose=z[f"{kind}_pose"],
                     qpos=z[f"{kind}_qpos"], qvel=z[f"{kind}_qvel"],
                     reward=z[f"{kind}_reward"], outcome=str(z[f"{kind}_outcome"]))
        self._check(ep)
        return ep

    def rollout(self) -> Episode:
        """A greedy episode of the agent saved in the checkpoint (simulated now)."""
        from ..training.rundir import RunError
        from ..training.train import (
            check_checkpoint,
            make_env,
            one_blas_thread,
            restore_agent,
            run_episode,
        )

        state = self.run.load_checkpoint()
        if state is None:
            raise RunError(f"{self.run.path}: no checkpoint (the run has not finished an "
                           f"episode)")
        cfg = self.full_config()
        check_checkpoint(self.run, cfg, state)
        with one_blas_thread():
            env = make_env(cfg, self.scenario)
            agent = restore_agent(cfg, state, self.run.checkpoint_path)
            ro = run_episode(env, agent, learn=False, greedy=True)
        a = ro.arrays()
        ep = Episode(label="greedy", number=None, kind="greedy", pose=a["pose"],
                     qpos=a["qpos"], qvel=a["qvel"], reward=a["reward"],
                     outcome=str(a["outcome"]))
        self._check(ep)
        return ep

    def full_config(self) -> dict:
        """The saved configuration completed with today's defaults for keys added since
        the run was made (so older runs can still be rolled out)."""
        from ..config import ConfigError, resolve

        try:
            return resolve(self.cfg.get("algo"), self.run.config_path)
        except ConfigError:
            return self.cfg

    def _check(self, ep: Episode):
        from ..training.rundir import RunError

        m = self.model
        T = len(ep.reward)
        if ep.qpos.ndim != 2 or ep.qpos.shape[1] != m.nq or ep.qvel.shape[1] != m.nv:
            raise RunError(f"{self.run.path}: episode {ep.label} was recorded with another "
                           f"model (qpos width {ep.qpos.shape[-1]}, model nq {m.nq})")
        if len(ep.qpos) != T + 1 or len(ep.qvel) != T + 1 or len(ep.pose) != T + 1:
            raise RunError(f"{self.run.path}: episode {ep.label}: inconsistent array lengths")

    # -- frames -------------------------------------------------------------------------------

    def base_overlay(self) -> Overlay:
        sc = self.scenario
        ov = Overlay()
        if sc.shortest is not None and len(sc.shortest.waypoints) > 1:
            ov.lines.append(Polyline(sc.shortest.waypoints, PATH_RGBA, 0.05, OVERLAY_Z,
                                     "flat"))
        ov.discs.append((sc.goal, sc.goal_radius, GOAL_RGBA))
        ov.discs.append((sc.start[:2], 0.1, START_RGBA))
        self.model  # noqa: B018  (builds the floor checker)
        ov.boxes = list(self._floor)
        return ov

    def frames(self, ep: Episode, camera: str = "top", beams: bool = False,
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
            if camera == "top":
                lines = lines + heading_arrow(ep.pose[t], self.scenario.bounds)
            ov = Overlay(lines=lines, discs=base.discs, boxes=base.boxes)
            if text:
                status = ep.outcome if t == T else "running"
                ov.text = (f"{ep.title} | step {t}/{T} | return {ret[t]:+.1f} | {status}")
            if yaw is not None:
                fr.track((ep.pose[t, 0], ep.pose[t, 1], yaw[t]))
            frame = fr.render(d, camera, ov)
            yield frame
        for _ in range(hold):
            yield frame

    def video(self, ep: Episode, out, fps: float | None = None, camera: str = "top",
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
        from ..training.rundir import RunError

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


def heading_arrow(pose, bounds) -> list:
    """The robot's heading for the top view: a white arrow on a dark outline from the
    centre of the robot at `pose` (x, y, yaw), long enough to read at any arena size."""
    x, y, yaw = (float(v) for v in pose[:3])
    xmin, ymin, xmax, ymax = bounds
    length = max(0.3, 0.045 * max(xmax - xmin, ymax - ymin))
    c, s = np.cos(yaw), np.sin(yaw)
    tip = np.array([x + length * c, y + length * s])
    head = 0.4 * length

    def back(angle):
        return tip - head * np.array([np.cos(yaw + angle), np.sin(yaw + angle)])

    pts = [np.array([x, y]), tip]
    barbs = [back(0.6), tip, back(-0.6)]
    width = 0.12 * length
    out = []
    for rgba, w, dz in ((ARROW_OUTLINE_RGBA, 2.2 * width, 0.0), (ARROW_RGBA, width, 0.002)):
        out += [Polyline(np.array(pts), rgba, w, ARROW_Z + dz, "flat"),
                Polyline(np.array(barbs), rgba, w, ARROW_Z + dz, "flat")]
    return out


def arena_look(m: mujoco.MjModel, scenario) -> list:
    """The colours of every picture of an arena (previews, replays, stills): obstacles
    one matte OBSTACLE_RGBA, walls WALL_RGBA, a floor left at MuJoCo's default grey made
    light (so boxes without a colour of their own stand out from it), a textured floor
    as flat colours (returned: the overlay boxes of its squares, _untextured_floor), no
    glare on box tops seen from above, and a brighter headlight in an arena without
    lights."""
    _recolor_boxes(m, scenario.obstacles, OBSTACLE_RGBA)
    _recolor_boxes(m, scenario.walls, WALL_RGBA)
    default = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/>"
                                             "</worldbody></mujoco>").geom_rgba[0]
    for g in np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE):
        if m.geom_matid[g] < 0 and np.allclose(m.geom_rgba[g], default):
            m.geom_rgba[g] = FLOOR_RGBA
    m.vis.headlight.specular[:] = 0.1
    if m.nlight == 0:  # the headlight alone (ambient 0.1 + diffuse 0.4) shows colours dim
        m.vis.headlight.ambient[:] = 0.35
        m.vis.headlight.diffuse[:] = 0.6
    return _untextured_floor(m, scenario)


def _recolor_boxes(m: mujoco.MjModel, boxes, rgba) -> None:
    """Paint the geoms of `boxes` (scenario Boxes) a matte `rgba` in this model."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    robot = m.body("robot/chassis").id
    wanted = [(np.array(b.center), np.array(b.half)) for b in boxes]
    for g in range(m.ngeom):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX or m.body_rootid[m.geom_bodyid[g]] == robot:
            continue
        xy, half = d.geom_xpos[g][:2], m.geom_size[g][:2]
        if any(np.allclose(xy, c, atol=1e-6) and np.allclose(half, h, atol=1e-6)
               for c, h in wanted):
            m.geom_rgba[g] = rgba
            m.geom_matid[g] = -1


def _untextured_floor(m: mujoco.MjModel, scenario, cell: float = 1.0,
                      max_cells: int = 4000) -> list:
    """Replace a textured floor by its light colour plus darker 1 m squares as overlay
    boxes (returned): sampling a texture doubles the cost of a frame on llvmpipe, and
    metre squares give the viewer the scale.  Untextured floors are left alone."""
    xmin, ymin, xmax, ymax = scenario.bounds
    nx, ny = int(np.ceil((xmax - xmin) / cell - 1e-9)), int(np.ceil((ymax - ymin) / cell - 1e-9))
    boxes = []
    for g in np.flatnonzero(m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE):
        mat = m.geom_matid[g]
        if mat < 0:
            continue
        tex = int(m.mat_texid[mat][mujoco.mjtTextureRole.mjTEXROLE_RGB])
        if tex < 0 or m.tex_nchannel[tex] < 3:
            continue
        w, h, nc = m.tex_width[tex], m.tex_height[tex], m.tex_nchannel[tex]
        img = m.tex_data[m.tex_adr[tex]:m.tex_adr[tex] + w * h * nc].reshape(h, w, nc)
        # A texture is modulated by the lit material colour, which the lights saturate
        # (so a floor seen from above shows the texture's own colours); an untextured
        # surface is lit: divide by the light falling on an upward face, no specular.
        light = _upward_light(m)
        tint = m.mat_rgba[mat][:3]
        c1 = np.clip(img[0, 0, :3] / 255.0 * tint / light, 0, 1)
        c2 = np.clip(img[0, w - 1, :3] / 255.0 * tint / light, 0, 1)
        m.mat_texid[mat][mujoco.mjtTextureRole.mjTEXROLE_RGB] = -1
        m.mat_rgba[mat] = tuple(c1) + (1.0,)
        m.mat_specular[mat] = 0.0
        m.mat_shininess[mat] = 0.0
        m.mat_reflectance[mat] = 0.0
        if np.allclose(c1, c2) or nx * ny > max_cells:
            continue
        rgba = tuple(float(v) for v in c2) + (1.0,)
        for i in range(nx):
            for j in range(ny):
                if (i + j) % 2:  # dark at the floor's corner, as MuJoCo's checker
                    continue
                x0, y0 = xmin + i * cell, ymin + j * cell
                x1, y1 = min(x0 + cell, xmax), min(y0 + cell, ymax)
                boxes.append((((x0 + x1) / 2, (y0 + y1) / 2, 0.0005),
                              ((x1 - x0) / 2, (y1 - y0) / 2, 0.0005), 0.0, rgba))
        break
    return boxes


def _upward_light(m: mujoco.MjModel) -> np.ndarray:
    """Ambient plus diffuse light (RGB) on an upward face seen from above: the headlight
    and every directional light shining down (others counted fully)."""
    hl = m.vis.headlight
    total = np.array(hl.ambient, float) + (np.array(hl.diffuse, float) if hl.active else 0)
    for i in range(m.nlight):
        if not m.light_active[i]:
            continue
        down = max(0.0, -float(m.light_dir[i][2]))
        total += m.light_ambient[i] + m.light_diffuse[i] * (
            down if m.light_type[i] == mujoco.mjtLightType.mjLIGHT_DIRECTIONAL else 1.0)
    return np.maximum(total, 1e-3)


_GL_HINTS = {
    "egl": "install Mesa's EGL (libegl1, libgl1-mesa-dri) or a GPU driver",
    "glfw": "glfw needs a display; use MUJOCO_GL=egl off-screen",
    "glx": "glx needs a display; use MUJOCO_GL=egl off-screen",
    "osmesa": "install libosmesa6, or use MUJOCO_GL=egl",
}


def _gl_error(what: str, exc: BaseException, caught=()) -> RenderError:
    """A one-line RenderError naming the backend, the backend's own complaint and a hint."""
    backend = os.environ.get("MUJOCO_GL", "(unset)")
    try:  # the value mujoco read when it was imported is the one in use
        from mujoco.rendering.classic import gl_context

        used = str(getattr(gl_context, "_MUJOCO_GL", backend.lower().strip()))
    except ImportError:
        used = backend.lower().strip()
    if used != backend.lower().strip():
        backend = (f"{used or '(unset, so glfw)'}, read when mujoco was imported before "
                   f"qoselm_mj set MUJOCO_GL={backend}")
    said = []
    for w in caught:  # e.g. glfw: "X11: The DISPLAY environment variable is missing"
        text = " ".join(str(w.message).split())
        text = re.sub(r"^\(\d+\) b(['\"])(.*)\1$", r"\2", text)  # glfw: (65550) b'...'
        if text and text not in said:
            said.append(text)
    said.append(" ".join(str(exc).split()) or type(exc).__name__)
    hint = _GL_HINTS.get(used or "glfw")
    return RenderError(f"{what} with MUJOCO_GL={backend}: {'; '.join(said[:2])}"
                       + (f" ({hint})" if hint else ""))


_DEFERRED_WARNINGS: list = []  # GL warnings from importing dm_control, shown with errors


def _task():
    """qoselm_mj.world.task, with dm_control's GL set-up failure (raised when dm_control is
    first imported) turned into a RenderError.  What the GL back end warns about on that
    import (glfw: no display) is held back and becomes part of a context error, or is
    shown once a context works."""
    import sys

    if "qoselm_mj.world.task" in sys.modules:
        return sys.modules["qoselm_mj.world.task"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            from ..world import task
        except ImportError as e:
            if "dm_control" in str(getattr(e, "name", "") or "") or "GL" in str(e):
                raise _gl_error("cannot initialise OpenGL", e, caught) from None
            raise
    _DEFERRED_WARNINGS.extend(caught)
    return task


# ------------------------------------------------------------------------------ CLI

def default_output(run_path, which, kind_given: str | None, still: bool, gif: bool):
    """RUN/video_<episode>[_<kind>].mp4|.gif, or RUN/paths[_<kind>].png for --still."""
    from pathlib import Path

    suffix = f"_{kind_given}" if kind_given else ""
    if still:
        return Path(run_path) / f"paths{suffix}.png"
    return Path(run_path) / f"video_{which}{suffix}{'.gif' if gif else '.mp4'}"


def _cmd_render(args):
    from pathlib import Path

    from ..fileio import check_writable

    try:
        size = parse_size(args.size)
    except ValueError as e:
        raise RenderError(f"--size: {e}") from None
    if args.still and (args.gif or args.beams or args.camera != "top" or args.fps
                       or args.episode is not None):
        raise RenderError("--still draws all paths from above; it takes only --kind, --size "
                          "and -o")
    which = args.episode if args.episode is not None else "best"
    if which == "greedy" and args.kind == "train":
        raise RenderError("--episode greedy rolls out the saved agent greedily; --kind "
                          "train does not apply")
    out = Path(args.output) if args.output else None
    if out is not None:
        want = ".png" if args.still else (".gif" if args.gif else None)
        ext = out.suffix.lower()
        if want and ext != want:
            raise RenderError(f"{out}: must end in {want}"
                              + (" with --still" if args.still else " with --gif"))
        if not want and ext not in (".mp4", ".gif"):
            raise RenderError(f"{out}: a video must end in .mp4 (or .gif)")
    samples = args.msaa if args.msaa is not None else (STILL_SAMPLES if args.still
                                                      else VIDEO_SAMPLES)
    import contextlib

    with RunRenderer(args.run, size, samples=samples) as rr, contextlib.ExitStack() as hold:
        if out is None:
            out = default_output(rr.run.path, which, args.kind, args.still, args.gif)
        check_writable(out)
        into_run = out.resolve().parent == rr.run.path.resolve()
        if args.still:
            img = rr.still(args.kind)
            if into_run:  # writing into the run: its one writer
                hold.enter_context(rr.run.lock("render"))
            write_png(out, img)
            print(f"wrote {out}")
            return 0
        ep = rr.episode(which, args.kind)
        if into_run:
            hold.enter_context(rr.run.lock("render"))
        info = rr.video(ep, out, fps=args.fps, camera=args.camera, beams=args.beams,
                        hold_s=args.hold, text=not args.no_text)
    what = ep.title + ("" if ep.number is None or which == ep.number else f" ({which})")
    print(f"wrote {out}: {what}, {ep.steps} steps, {ep.outcome}; {info['frames']} frames "
          f"{size[0]}x{size[1]} at {info['fps']:g} fps")
    return 0


def register_cli(sub, parser_class):
    import argparse

    def episode(text):
        try:
            return parse_episode(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    from .. import argtypes

    fps = argtypes.number(0.0, 240.0, lo_open=True)
    seconds = argtypes.number(0.0, 60.0)

    p = sub.add_parser(
        "render", help="video of an episode of a run, or a still of all its paths",
        description="Replay the stored MuJoCo states (qpos/qvel) of one episode of a run "
                    "directory exactly (no re-simulation) into an H.264 MP4 (or a GIF), "
                    "with the route so far (red), the planner's shortest path (blue), start "
                    "and goal, optionally the rangefinder beams, and a text line (episode, "
                    "step, return so far, outcome).  --still draws every stored path over "
                    "the arena instead (early episodes faint, later ones strong).")
    p.add_argument("run", help="run directory (from qoselm-mj train)")
    p.add_argument("--episode", type=episode, default=None,
                   help="N (1-based), first, last, best (default) or greedy.  best: of the "
                        "stored episodes whose rollout of --kind reached the goal, the one "
                        "with the shortest path; if none did, the one with the highest "
                        "return (earliest on ties).  greedy: roll out the agent saved in "
                        "the checkpoint greedily now and render that")
    p.add_argument("--kind", choices=KINDS, default=None,
                   help="which stored rollout of the episode: greedy (the evaluation "
                        "after training episode N; default when stored) or train (the "
                        "exploring, learning episode)")
    p.add_argument("--camera", choices=("top", "chase"), default="top",
                   help="top: the whole arena from above (default); chase: behind the robot")
    p.add_argument("--size", default="640x480", help="WxH, multiples of 16 (default 640x480)")
    p.add_argument("--fps", type=fps, default=None,
                   help="frames per second (default 1 / control_timestep: real time)")
    p.add_argument("--hold", type=seconds, default=1.0,
                   help="seconds to hold the last frame (default 1)")
    p.add_argument("--beams", action="store_true", help="draw the rangefinder beams")
    p.add_argument("--no-text", action="store_true", help="no text line")
    p.add_argument("--gif", action="store_true", help="write a GIF instead of an MP4")
    p.add_argument("--msaa", type=int, choices=(0, 2, 4, 8), default=None,
                   help=f"anti-aliasing samples (default {VIDEO_SAMPLES} for videos: "
                        f"fastest; {STILL_SAMPLES} for --still)")
    p.add_argument("--still", action="store_true",
                   help="a PNG of all stored paths of --kind (default RUN/paths.png)")
    p.add_argument("-o", "--output",
                   help="output file (default RUN/video_<episode>[_<kind>].mp4|.gif)")
    p.set_defaults(func=_cmd_render)
