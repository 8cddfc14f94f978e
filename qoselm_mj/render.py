"""Off-screen rendering of arenas and robot episodes (EGL; CPU-only through Mesa works).

`qoselm_mj/__init__.py` sets MUJOCO_GL=egl before mujoco is imported unless the user chose
a backend.  One `FrameRenderer` owns one GL context; use one per process (mixing renderers
in a process has given black frames).  Shadows and reflections are off for speed.

Overlays are drawn into the 3D scene (so they follow the camera): polylines as thin flat
capsules just above the floor (the robot's trail, the planner's shortest path), discs for
markers, and rangefinder beams; a text line is drawn on the image afterwards.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import mujoco
import numpy as np

TRAIL_RGBA = (0.95, 0.15, 0.1, 1.0)  # red, like the paper's robot route
PATH_RGBA = (0.1, 0.35, 0.95, 1.0)  # blue, like the paper's "better path"
BEAM_RGBA = (1.0, 0.75, 0.0, 0.6)
OVERLAY_Z = 0.006


class RenderError(RuntimeError):
    """Rendering is impossible here (one-line message naming the GL backend)."""


@dataclass
class Polyline:
    points: np.ndarray  # (K, 2) or (K, 3)
    rgba: tuple = TRAIL_RGBA
    width: float = 0.03  # metres
    z: float = OVERLAY_Z


@dataclass
class Overlay:
    lines: list = field(default_factory=list)
    discs: list = field(default_factory=list)  # (xy, radius, rgba)
    beams: list = field(default_factory=list)  # (origin xyz, end xyz, rgba)
    text: str | None = None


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
                 max_geom: int = 20000):
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        try:
            self._r = mujoco.Renderer(model, height, width, max_geom=max_geom)
        except Exception as e:  # GL context creation fails in many backend-specific ways
            backend = os.environ.get("MUJOCO_GL", "(unset)")
            msg = " ".join(str(e).split()) or type(e).__name__
            raise RenderError(f"cannot create an OpenGL context with MUJOCO_GL={backend}: "
                              f"{msg}") from None
        self.model = model
        self.width, self.height = width, height
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[4] = 0  # rangefinder sites
        self._opt.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = 0  # beams are an overlay
        self._top = None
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

    def render(self, data: mujoco.MjData, camera: str = "top",
               overlay: Overlay | None = None) -> np.ndarray:
        """One RGB frame (H, W, 3) uint8."""
        r = self._r
        cam = self._top if (camera == "top" and self._top is not None) else camera
        r.update_scene(data, camera=cam, scene_option=self._opt)
        if overlay is not None:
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
    for a, b in zip(pts[:-1], pts[1:]):
        if np.allclose(a, b):
            continue
        _add_segment(scene, a, b, line.width / 2, line.rgba)


def _add_disc(scene, xy, radius, rgba):
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CYLINDER,
                        np.array([radius, radius, 0.002]),
                        np.array([xy[0], xy[1], OVERLAY_Z]), np.eye(3).ravel(),
                        np.asarray(rgba, np.float32))
    g.category = mujoco.mjtCatBit.mjCAT_DECOR
    scene.ngeom += 1


def draw_text(img: np.ndarray, text: str) -> np.ndarray:
    """Draw a line of text in the top-left corner on a dark band (PIL's bitmap font)."""
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    try:
        font = ImageFont.load_default(size=max(12, img.shape[0] // 32))
    except TypeError:  # old Pillow
        font = ImageFont.load_default()
    box = d.textbbox((6, 4), text, font=font)
    d.rectangle((0, 0, box[2] + 6, box[3] + 4), fill=(0, 0, 0))
    d.text((6, 4), text, fill=(255, 255, 255), font=font)
    return np.asarray(im)


def write_png(path, img: np.ndarray) -> None:
    """Write a PNG atomically (temporary file in the same directory, then rename)."""
    import imageio.v3 as iio

    from .fileio import atomic_path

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
    """Top-down PNG of a scenario with the robot at the start and the shortest path."""
    from .task import build_model

    model = build_model(scenario)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with FrameRenderer(model, *size) as fr:
        fr.frame_arena(scenario.bounds)
        ov = scenario_overlay(scenario)
        length = "unreachable" if scenario.shortest is None else f"{scenario.shortest.length:.2f} m"
        ov.text = f"{scenario.name}: {len(scenario.obstacles)} obstacles, shortest path {length}"
        img = fr.render(data, "top", ov)
    write_png(path, img)
