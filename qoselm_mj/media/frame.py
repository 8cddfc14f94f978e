"""Off-screen frames of a MuJoCo model from a camera, with overlays (EGL; CPU-only through
Mesa works).

`qoselm_mj/__init__.py` sets MUJOCO_GL=egl before mujoco is imported unless the user chose
a backend.  One `FrameRenderer` owns one GL context; use one per process (mixing renderers
in a process has given black frames).  Shadows and reflections are off for speed.

Overlays are drawn into the 3D scene (so they follow the camera): polylines as thin flat
capsules or strips just above the floor (the robot's trail, the planner's shortest path),
discs for markers, matte boxes, and rangefinder beams; a text line is drawn on the image
afterwards.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .gl import create_renderer

TRAIL_RGBA = (0.95, 0.15, 0.1, 1.0)  # red, like the paper's robot route
PATH_RGBA = (0.1, 0.35, 0.95, 1.0)  # blue, like the paper's "better path"
BEAM_RGBA = (0.55, 0.05, 0.75, 0.9)  # purple: stands out on the light floor and grey boxes
NO_HIT_RGBA = (0.55, 0.05, 0.75, 0.3)  # a beam that hit nothing: the same purple, faint
OVERLAY_Z = 0.006
# The headlight (ambient, diffuse) at least, for the chase camera: the arenas light their
# boxes from straight above, so the sides the chase camera sees were near-black.
CHASE_HEADLIGHT = (0.3, 0.5)
VIDEO_SAMPLES = 0  # multisampling for videos: off renders ~2-3x faster on llvmpipe
STILL_SAMPLES = 4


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
    discs: list = field(default_factory=list)  # (xy, radius, rgba[, z]); z: OVERLAY_Z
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
        self._r = create_renderer(model, height, width, max_geom)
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

    def frame_arena(self, bounds, pad: float = 0.3, top_px: int | None = None,
                    bottom_px: int | None = None) -> None:
        """Make camera "top" a straight-down view that fits `bounds` in this frame size,
        clear of the text band at the top (top_px rows, default text_band_px) and of a
        video player's controls at the bottom (bottom_px, default 1/7 of the height:
        a paused browser video draws its controls, about 60 px, over the bottom of the
        picture)."""
        xmin, ymin, xmax, ymax = bounds
        h = self.height
        top_px = text_band_px(h) if top_px is None else top_px
        bottom_px = h // 7 if bottom_px is None else bottom_px
        free = max(0.2, 1.0 - (top_px + bottom_px) / h)  # share of the rows for the arena
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.elevation = -90.0
        cam.azimuth = 90.0
        t = np.tan(np.radians(self.model.vis.global_.fovy) / 2)
        aspect = self.width / h
        half_h = max(((ymax - ymin) / 2 + pad) / free, ((xmax - xmin) / 2 + pad) / aspect)
        m_per_px = 2 * half_h / h
        # the arena's centre sits midway between the two margins
        cy = (ymin + ymax) / 2 + (top_px - bottom_px) / 2 * m_per_px  # image up = +y
        cam.lookat[:] = [(xmin + xmax) / 2, cy, 0.0]
        cam.distance = half_h / t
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
        hl = self.model.vis.headlight
        saved = (hl.ambient.copy(), hl.diffuse.copy())
        if camera == "chase":  # box sides face the camera there, lit by the headlight
            hl.ambient[:] = np.maximum(hl.ambient, CHASE_HEADLIGHT[0])  # alone: near-black
            hl.diffuse[:] = np.maximum(hl.diffuse, CHASE_HEADLIGHT[1])
        try:
            r.update_scene(data, camera=cam, scene_option=self._opt)
            if overlay is not None:
                for centre, half, yaw, rgba in overlay.boxes:
                    _add_box(r.scene, centre, half, yaw, rgba)
                for line in overlay.lines:
                    add_polyline(r.scene, line)
                for xy, radius, rgba, *z in overlay.discs:
                    _add_disc(r.scene, xy, radius, rgba, z[0] if z else OVERLAY_Z)
                for a, b, rgba in overlay.beams:
                    _add_segment(r.scene, np.asarray(a), np.asarray(b), 0.006, rgba,
                                 mujoco.mjtGeom.mjGEOM_CAPSULE)
            img = r.render()
        finally:
            hl.ambient[:], hl.diffuse[:] = saved
        if overlay is not None and overlay.text:
            img = draw_text(img, overlay.text)
        return img



# ------------------------------------------------------------------------------ scene geoms

_DECOR = mujoco.mjtCatBit.mjCAT_DECOR


def _yaw_mat(c: float, s: float) -> np.ndarray:
    """The rotation (row-major 3x3, flattened) by a yaw with cosine c and sine s."""
    return np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])


def _add_geom(scene, gtype, size, pos, mat, rgba, matte: bool = False):
    """Initialise the scene's next free geom as a decoration and return it (None, and
    nothing drawn, when the scene is full).  matte: no specular highlight."""
    if scene.ngeom >= scene.maxgeom:
        return None
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, gtype, np.asarray(size, float), np.asarray(pos, float),
                        np.asarray(mat, float), np.asarray(rgba, np.float32))
    if matte:
        g.specular = 0.0
        g.shininess = 0.0
    g.category = _DECOR
    scene.ngeom += 1
    return g


def _add_segment(scene, a, b, width, rgba, gtype=mujoco.mjtGeom.mjGEOM_CAPSULE):
    """A capsule (or another connector type) of radius `width` from a to b."""
    g = _add_geom(scene, gtype, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
    if g is not None:
        mujoco.mjv_connector(g, gtype, width, np.asarray(a, float), np.asarray(b, float))


def _add_flat_segment(scene, a, b, width, rgba):
    """A thin horizontal box from a to b (extended by half the width at both ends so
    consecutive segments overlap at the joints), without specular highlights."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = float(np.hypot(dx, dy))
    if length < 1e-9:
        return
    _add_geom(scene, mujoco.mjtGeom.mjGEOM_BOX,
              np.array([length / 2 + width / 2, width / 2, 1e-5]),
              (np.asarray(a, float) + np.asarray(b, float)) / 2,
              _yaw_mat(dx / length, dy / length), rgba, matte=True)


def _add_box(scene, centre, half, yaw, rgba):
    """A matte box of half sizes `half` at `centre`, turned by `yaw`."""
    _add_geom(scene, mujoco.mjtGeom.mjGEOM_BOX, half, centre,
              _yaw_mat(np.cos(yaw), np.sin(yaw)), rgba, matte=True)


def _add_disc(scene, xy, radius, rgba, z: float = OVERLAY_Z):
    """A flat marker of `radius` at xy, on the floor (or at height z)."""
    # A flat ellipsoid, not a cylinder: mujoco 4 reads a decor cylinder's size as (radius,
    # half-height), so (r, r, h) became a drum r tall, drawn off-place from above.
    _add_geom(scene, mujoco.mjtGeom.mjGEOM_ELLIPSOID, np.array([radius, radius, 0.002]),
              np.array([xy[0], xy[1], z]), np.eye(3).ravel(), rgba)


def add_polyline(scene, line: Polyline):
    """Draw `line` into `scene` as segments (at most about half the free geoms)."""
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



def text_band_px(height: int) -> int:
    """Rows the text band of draw_text covers in a frame `height` rows tall."""
    return max(12, height // 32) + 12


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

    from ..fileio import write_bytes

    # Encoded in memory, then written atomically: an encoder writing to a file on a full
    # disk failed again in its __del__ and printed a traceback after the error line.
    write_bytes(path, iio.imwrite("<bytes>", img, extension=".png"), suffix=".png")

