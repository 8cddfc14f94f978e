"""How every picture of an arena looks: the model restyled for a view from above (matte
grey obstacles, dark walls, a light floor with metre squares instead of a texture), the
start, goal and shortest path drawn over it, the robot's heading arrow, and the scenario
preview still (`qoselm-mj scenario preview`).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from .frame import (
    OVERLAY_Z,
    PATH_RGBA,
    STILL_SAMPLES,
    FrameRenderer,
    Overlay,
    Polyline,
    write_png,
)
from .gl import RenderError, import_task

OBSTACLE_RGBA = (0.30, 0.32, 0.36, 1.0)  # obstacles are grey, so red is the route
WALL_RGBA = (0.16, 0.17, 0.20, 1.0)
# The chase camera sees the boxes' sides, which the arenas' overhead light leaves dark:
# there the obstacles are drawn this lighter grey (the same grey to the eye).
CHASE_OBSTACLE_RGBA = (0.58, 0.60, 0.65, 1.0)
FLOOR_RGBA = (0.92, 0.92, 0.90, 1.0)  # for a floor left at MuJoCo's default grey
ARROW_RGBA = (1.0, 1.0, 1.0, 1.0)  # the robot's heading, white on a dark outline
ARROW_OUTLINE_RGBA = (0.05, 0.05, 0.08, 1.0)
ARROW_Z = 0.2  # above the robot's mast
ROBOT_RGBA = (1.0, 0.62, 0.05, 1.0)  # the robot seen from above: an orange disc
ROBOT_OUTLINE_RGBA = (0.05, 0.05, 0.08, 1.0)
START_RGBA = (0.1, 0.3, 0.95, 1.0)
GOAL_RGBA = (0.1, 0.8, 0.2, 0.5)


def scenario_overlay(scenario, path_width: float = 0.04, path_style: str = "capsule",
                     start_radius: float = 0.08) -> Overlay:
    """The shortest path (blue) and the goal and start markers of a scenario."""
    ov = Overlay()
    plan = scenario.shortest
    if plan is not None and len(plan.waypoints) > 1:
        ov.lines.append(Polyline(plan.waypoints, PATH_RGBA, path_width, OVERLAY_Z,
                                 path_style))
    ov.discs.append((scenario.goal, scenario.goal_radius, GOAL_RGBA))
    ov.discs.append((scenario.start[:2], start_radius, START_RGBA))
    return ov


def preview_scenario(scenario, path, size=(640, 480)) -> None:
    """Top-down PNG of a scenario with the robot at the start and the shortest path, in
    the colours of the replays (arena_look)."""
    if Path(path).suffix.lower() != ".png":
        raise RenderError(f"{path}: a preview is a PNG image; name it .png")
    model = import_task().build_model(scenario)
    floor = arena_look(model, scenario)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with FrameRenderer(model, *size, samples=STILL_SAMPLES) as fr:
        fr.frame_arena(scenario.bounds)  # framed as the replays are
        ov = scenario_overlay(scenario)
        ov.boxes = floor
        ov.lines += heading_arrow(scenario.start, scenario.bounds)
        ov.discs += robot_marker(scenario.start, scenario.bounds)
        length = "unreachable" if scenario.shortest is None else f"{scenario.shortest.length:.2f} m"
        ov.text = (f"{scenario.name}: {len(scenario.obstacles)} obstacles, "
                   f"{len(scenario.walls)} walls, shortest path {length}")
        img = fr.render(data, "top", ov)
    write_png(path, img)


def robot_marker(pose, bounds) -> list:
    """The robot for the top view: an orange disc on a dark rim, drawn above the robot
    and under its heading arrow, at least the robot's size and large enough to find in
    any arena (the robot alone is a few pixels across in a 10 m arena)."""
    x, y = float(pose[0]), float(pose[1])
    xmin, ymin, xmax, ymax = bounds
    r = max(0.15, 0.02 * max(xmax - xmin, ymax - ymin))
    return [((x, y), 1.15 * r, ROBOT_OUTLINE_RGBA, ARROW_Z - 0.006),
            ((x, y), r, ROBOT_RGBA, ARROW_Z - 0.003)]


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
                # 20 um thin: the side faces of a thicker square drew a dark 1 px seam
                # where a square's side faced the camera (hand_hall, 1 m from the west wall)
                boxes.append((((x0 + x1) / 2, (y0 + y1) / 2, 0.001),
                              ((x1 - x0) / 2, (y1 - y0) / 2, 1e-5), 0.0, rgba))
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
