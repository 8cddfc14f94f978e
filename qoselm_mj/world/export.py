"""A scenario with the robot as one plain MJCF file, for MuJoCo's own tools.

    qoselm-mj scenario export paper_fig7 -o fig7_robot.xml
    python -m mujoco.viewer --mjcf fig7_robot.xml

The file is the model the task simulates (`task.build_spec`: the arena, the robot
attached at the start pose with the prefix "robot/", its rangefinder fan, the physics
options of the robot file, the "top" and "chase" cameras), written by MuJoCo's own
`MjSpec.to_xml`, with the free camera framed on the arena (``<statistic>`` centre and
extent, ``<visual><global>`` azimuth and elevation).  Nothing refers to the scenario file
or models/robot.xml any more; asset files (a texture image, say) are named by absolute
path so the file loads from any folder.  Floats are written as MuJoCo writes them (to
about 7 significant digits), so the export simulates like the task's model up to that
rounding, not bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

VIEW_ELEVATION = -60.0  # degrees: the arena from above at a slant
VIEW_AZIMUTH = 90.0  # looking along +y, x to the right as in the top view


def arena_framing(bounds) -> tuple[tuple[float, float, float], float]:
    """(centre, extent) for MuJoCo's default free camera to show the whole floor: it sits
    1.5 extents from the centre (mjv_defaultFreeCamera)."""
    xmin, ymin, xmax, ymax = bounds
    centre = ((xmin + xmax) / 2, (ymin + ymax) / 2, 0.0)
    return centre, 0.55 * math.hypot(xmax - xmin, ymax - ymin)


def frame_model(model, bounds) -> None:
    """Point the default free camera of a compiled MjModel at the arena (viewer start)."""
    centre, extent = arena_framing(bounds)
    model.stat.center[:] = centre
    model.stat.extent = extent
    model.vis.global_.azimuth = VIEW_AZIMUTH
    model.vis.global_.elevation = VIEW_ELEVATION


def export_mjcf(scenario, out, n_beams: int | None = None, fov: float | None = None,
                cutoff: float | None = None) -> dict:
    """Write `scenario` (a Scenario) with the robot to `out` as one MJCF file.

    Returns {"path", "bytes", "bodies", "geoms", "sensors", "actuators", "asset_files"}.
    """
    from ..fileio import write_text
    from .robot import DEFAULT_BEAMS, DEFAULT_CUTOFF, DEFAULT_FOV
    from .task import build_spec

    spec = build_spec(scenario, DEFAULT_BEAMS if n_beams is None else n_beams,
                      DEFAULT_FOV if fov is None else fov,
                      DEFAULT_CUTOFF if cutoff is None else cutoff)
    centre, extent = arena_framing(scenario.bounds)
    spec.stat.center = list(centre)
    spec.stat.extent = extent
    spec.visual.global_.azimuth = VIEW_AZIMUTH
    spec.visual.global_.elevation = VIEW_ELEVATION
    files = _absolute_asset_paths(spec, Path(scenario.path).parent)
    spec.modelname = f"{spec.modelname or scenario.name}_with_robot"
    model = spec.compile()  # to_xml writes a compiled spec
    text = spec.to_xml()
    write_text(out, text)
    return {"path": str(out), "bytes": len(text.encode()), "bodies": model.nbody,
            "geoms": model.ngeom, "sensors": model.nsensor, "actuators": model.nu,
            "asset_files": files}


def _absolute_asset_paths(spec, base: Path) -> list[str]:
    """Rewrite file references of textures, meshes, heightfields and skins as absolute
    paths (resolved as MuJoCo would: against the asset folder, then the model's)."""
    dirs = {"textures": spec.texturedir, "meshes": spec.meshdir, "hfields": "",
            "skins": ""}
    files = []
    for kind, sub in dirs.items():
        for a in getattr(spec, kind, ()):
            f = getattr(a, "file", "")
            if not f:
                continue
            p = Path(f)
            if not p.is_absolute():
                p = (base / (sub or "") / p).resolve()
            a.file = str(p)
            files.append(str(p))
    if files:
        spec.texturedir = spec.meshdir = ""
    return files
