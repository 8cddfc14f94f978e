"""Scenario files: hand-written MJCF arenas, checked and turned into 2D geometry.

A scenario is an ordinary MJCF file:

* one horizontal ``<geom type="plane">`` at z = 0 with a finite size: the floor, whose
  extent is the arena;
* any number of upright ``<geom type="box">`` obstacles (walls are boxes too; a geom whose
  name starts with ``wall`` or whose class is ``wall`` counts as a wall in summaries);
* a ``<site name="start">`` (position on the floor, heading = the site's x axis) and a
  ``<site name="goal">`` whose size is the goal radius.

The robot is not in the file: :mod:`qoselm_mj.world.task` attaches ``models/robot.xml``.
:func:`load_scenario` checks a file completely (XML, MuJoCo's own compiler, the rules above,
and reachability through :mod:`qoselm_mj.world.planner`) and raises :class:`ScenarioError` with a
one-line message naming the file, and the line or element where one is known.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from ..errors import QoselmError
from .geometry import BoxSet, point_in_rect
from .robot import models_dir, robot_info

# Refuse files whose size would make checking or planning slow rather than hang on them.
MAX_FILE_BYTES = 20_000_000  # a scenario file and everything it includes
MAX_GEOMS = 2000
MAX_BOXES = 400
MAX_XML_DEPTH = 100
MAX_INCLUDE_DEPTH = 8
MAX_ARENA = 1000.0  # metres: longest side of a floor, largest box extent
MAX_OUTSIDE = 1.0  # metres: how far outside the floor a box may stand (walls touch it)
MIN_GOAL_RADIUS = 0.05
# The planner keeps this much air between the robot's disc and any obstacle.
PLAN_MARGIN = 0.05
_NUMERIC_BAD = re.compile(r"(?i)(?<![a-z])(nan|[+-]?inf(inity)?)(?![a-z])")
_NUMERIC_ATTRS = {"pos", "size", "euler", "quat", "axisangle", "xyaxes", "zaxis", "fromto",
                  "rgba"}


class ScenarioError(QoselmError, ValueError):
    """A scenario file is unusable; str(error) is one line naming the file."""


@dataclass(frozen=True)
class Box:
    """An upright box obstacle, as seen from above."""

    name: str
    center: tuple[float, float]
    half: tuple[float, float]
    yaw: float
    top: float
    wall: bool = False


@dataclass(frozen=True)
class Scenario:
    """The checked 2D content of a scenario file."""

    name: str
    path: Path
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the floor
    boxes: tuple[Box, ...]
    start: tuple[float, float, float]  # x, y, heading (rad)
    goal: tuple[float, float]
    goal_radius: float
    robot_radius: float
    margin: float = PLAN_MARGIN
    shortest: object = field(default=None, compare=False, repr=False)

    @property
    def obstacles(self) -> tuple[Box, ...]:
        return tuple(b for b in self.boxes if not b.wall)

    @property
    def walls(self) -> tuple[Box, ...]:
        return tuple(b for b in self.boxes if b.wall)

    @property
    def size(self) -> tuple[float, float]:
        xmin, ymin, xmax, ymax = self.bounds
        return xmax - xmin, ymax - ymin

    @property
    def plan_radius(self) -> float:
        """Radius of the disc the planner keeps clear: robot radius plus margin."""
        return self.robot_radius + self.margin

    def box_set(self) -> BoxSet:
        return BoxSet([b.center for b in self.boxes], [b.half for b in self.boxes],
                      [b.yaw for b in self.boxes])

    def summary(self) -> str:
        w, h = self.size
        length = "unreachable" if self.shortest is None else f"{self.shortest.length:.3f} m"
        return (f"{self.name}: {len(self.obstacles)} obstacles, {len(self.walls)} walls, "
                f"arena {w:g} x {h:g} m, start ({self.start[0]:g}, {self.start[1]:g}), "
                f"goal ({self.goal[0]:g}, {self.goal[1]:g}) r {self.goal_radius:g}, "
                f"shortest path {length}")


# --------------------------------------------------------------------------- file lookup

def scenarios_dir() -> Path:
    return models_dir() / "scenarios"


def shipped_scenarios() -> dict[str, Path]:
    """Shipped scenario names and their files (none where the models folder cannot be read,
    e.g. a checkout inside a folder this user may not enter: a path still loads)."""
    d = scenarios_dir()
    try:
        return {p.stem: p for p in sorted(d.glob("*.xml"))} if d.is_dir() else {}
    except OSError:
        return {}


def resolve(scenario: str | Path) -> Path:
    """A shipped scenario name or a path, as a path (existence is checked on load)."""
    s = str(scenario)
    shipped = shipped_scenarios()
    if s in shipped and not Path(s).exists():
        return shipped[s]
    p = Path(s)
    if not p.suffix and not p.exists() and s not in shipped:
        names = ", ".join(shipped) or "none"
        raise ScenarioError(f"{s}: no such scenario file or shipped scenario "
                            f"(shipped: {names})")
    return p


# --------------------------------------------------------------------------- checking

def _fail(path, msg, line=None):
    where = f"{path}:{line}" if line else f"{path}"
    raise ScenarioError(f"{where}: {msg}")


def _file_bytes(p: Path, where: Path, label: str = "") -> bytes:
    """The bytes of a scenario file (label "": the main file) or of a file it includes
    (label names the <include>), after checking it is a regular file within the size
    limit; a ScenarioError at `where` otherwise."""
    if not p.exists():
        _fail(where, f"{label}no such file" + (f" (looked in {p.parent})" if label else ""))
    if p.is_dir() and not label:
        _fail(where, "is a directory, not a scenario file")
    if not p.is_file():
        _fail(where, f"{label}not a regular file")
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            _fail(where, f"{label}file is {size / 1e6:.0f} MB; scenario files are limited to "
                         f"{MAX_FILE_BYTES / 1e6:.0f} MB")
        return p.read_bytes()
    except OSError as e:
        _fail(where, f"{label}cannot read: {e.strerror or e}")


def _read_text(path: Path) -> str:
    raw = _file_bytes(path, path)
    if not raw.strip():
        _fail(path, "empty file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        _fail(path, f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})")


def _parse_xml(path: Path, text: str) -> ET.Element:
    try:
        return ET.fromstring(text)
    except ET.ParseError as e:
        line, col = e.position
        msg = str(e).split(":")[0]
        if "no element found" in msg or "unclosed token" in msg:
            _fail(path, f"XML ends early (truncated file?): {msg} at column {col}", line)
        _fail(path, f"not well-formed XML: {msg} at column {col}", line)


def _element_lines(text: str) -> dict[tuple[str, str], int]:
    """Line of each named element, keyed by (tag, name), from the file's own text."""
    import xml.parsers.expat

    lines: dict[tuple[str, str], int] = {}
    parser = xml.parsers.expat.ParserCreate()

    def start(tag, attrs):
        if "name" in attrs:
            lines.setdefault((tag, attrs["name"]), parser.CurrentLineNumber)

    parser.StartElementHandler = start
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError:
        pass
    return lines


def _prescan(path: Path, root: ET.Element) -> int:
    """Estimated geom count (after <replicate>), nesting depth, NaN/inf attributes and the
    size of everything <include>d (MuJoCo resolves includes against the main file's
    folder), without recursion: a file nested 100,000 deep is refused, not a crash."""
    if root.tag != "mujoco":
        _fail(path, f"root element is <{root.tag}>, expected <mujoco>")
    main_dir = path.parent
    total = path.stat().st_size
    count = 0
    dirs = [main_dir / d for c in root.iter("compiler")
            for d in (c.get("assetdir"), c.get("meshdir"), c.get("texturedir")) if d]
    stack = [(root, 1, 0, path, 0)]  # element, replicate multiplier, depth, file, include depth
    while stack:
        el, mult, depth, src, idepth = stack.pop()
        if depth > MAX_XML_DEPTH:
            _fail(src, f"elements nested more than {MAX_XML_DEPTH} levels deep")
        if el.tag in _PHYSICS_TAGS:
            def show(e):
                attrs = " ".join(f'{k}="{v}"' for k, v in e.attrib.items())[:60]
                return f"<{e.tag} {attrs}>" if attrs else f"<{e.tag}>"

            what = show(el) + "".join(show(c) for c in list(el)[:2])
            _fail(src, f"{what}: a scenario may not set physics options (<option>, <size>: "
                       f"gravity, timestep, solver, contacts, ...); they come from the "
                       f"robot file")
        for k, v in el.attrib.items():
            if k in _FILE_ATTRS and el.tag != "include":
                _check_asset(src, main_dir, dirs, el.tag, k, v)
            if k in _NUMERIC_ATTRS and _NUMERIC_BAD.search(v):
                name = el.get("name")
                what = f"<{el.tag} name='{name}'>" if name else f"<{el.tag}>"
                _fail(src, f"{what} attribute {k}=\"{v}\" is not finite")
        m = mult
        if el.tag == "replicate":
            try:
                m = mult * max(int(el.get("count", "1")), 0)
            except ValueError:
                m = mult
        if el.tag == "geom":
            count += m
            if count > MAX_GEOMS:
                _fail(path, f"more than {MAX_GEOMS} geoms; scenarios are limited to "
                            f"{MAX_GEOMS} geoms ({MAX_BOXES} obstacle boxes)")
        if el.tag == "include":
            sub = _read_include(src, main_dir, el.get("file"), idepth)
            total += sub[1]
            if total > MAX_FILE_BYTES:
                _fail(path, f"with its included files more than {MAX_FILE_BYTES / 1e6:.0f} "
                            f"MB; scenario files are limited to {MAX_FILE_BYTES / 1e6:.0f} MB")
            stack.extend((child, m, depth + 1, sub[2], idepth + 1) for child in sub[0])
        stack.extend((child, m, depth + 1, src, idepth) for child in el)
    return count


_PHYSICS_TAGS = ("option", "size")  # MuJoCo's global physics settings: the robot file's


def _check_asset(src: Path, main_dir: Path, dirs, tag: str, attr: str, name: str) -> None:
    """Refuse an asset file (<texture file>, <mesh file>, <hfield file>, <model file>, ...)
    that is there but not a regular file: MuJoCo would block for ever reading a FIFO or
    a device.  A missing one is left to MuJoCo's own error."""
    import stat

    p = Path(name)
    for cand in [p] if p.is_absolute() else [main_dir / p, *(d / p for d in dirs)]:
        try:
            mode = os.stat(cand).st_mode
        except OSError:
            continue
        if not stat.S_ISREG(mode):
            _fail(src, f"<{tag} {attr}=\"{name}\">: not a regular file (a FIFO, device or "
                       f"folder); asset files must be regular files")


def _read_include(src: Path, main_dir: Path, name, idepth: int):
    """(root element, size in bytes, path) of an included file, or a ScenarioError."""
    if not name:
        _fail(src, "<include> without a file attribute")
    if idepth >= MAX_INCLUDE_DEPTH:
        _fail(src, f"<include file=\"{name}\">: includes nested more than "
                   f"{MAX_INCLUDE_DEPTH} deep")
    inc = main_dir / name
    raw = _file_bytes(inc, src, f"<include file=\"{name}\">: ")
    size = len(raw)
    try:
        root = ET.fromstring(raw.decode("utf-8"))
    except (ET.ParseError, UnicodeDecodeError) as e:
        _fail(src, f"included file {name} is unreadable: {e}")
    if root.tag != "mujoco":
        _fail(src, f"included file {name}: root element is <{root.tag}>, expected <mujoco>")
    return root, size, inc


def _mujoco_message(e: Exception) -> tuple[str, int | None]:
    text = " ".join(str(e).split())
    text = re.sub(r"^(XML Error: )?(Error: )?", "", text)
    m = re.search(r"line (\d+)", text)
    return text, (int(m.group(1)) if m else None)


def _compile(path: Path):
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        model = spec.compile()
    except ValueError as e:
        msg, line = _mujoco_message(e)
        _fail(path, f"MuJoCo rejects the model: {msg}", line)
    return spec, model


def _geom_label(model, i, lines):
    name = model.geom(i).name
    if name:
        line = lines.get(("geom", name))
        return f"geom '{name}'" + (f" (line {line})" if line else "")
    return f"unnamed geom #{i}"


def load_scenario(scenario: str | Path, *, check_reachable: bool = True,
                  name: str | None = None, check_placement: bool = True) -> Scenario:
    """Read, check and summarise a scenario file (or a shipped scenario name).

    name: the scenario's name (default: the file name without .xml), e.g. for a run's
    copy of a scenario.  Raises ScenarioError with a one-line message on any problem.
    check_placement=False (with check_reachable=False): skip the rules on where the start
    and goal are (clear of boxes and edges, start outside the goal), for an editor that
    opens a file breaking them and shows where.
    """
    path = resolve(scenario)
    text = _read_text(path)
    root = _parse_xml(path, text)
    _prescan(path, root)
    lines = _element_lines(text)
    spec, model = _compile(path)
    return _extract(path, spec, model, lines, check_reachable, name, check_placement)


def _extract(path, spec, model, lines, check_reachable, name=None,
             check_placement=True) -> Scenario:
    """The Scenario of a compiled file, checked step by step (each step ScenarioError on
    the first problem): a static arena, one floor, box obstacles, the start and goal sites;
    then where start and goal are, and the shortest path."""
    robot = robot_info()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    _check_static(path, model, lines)
    floor, bounds = _floor(path, model, data, lines)
    boxes = tuple(_box(path, spec, model, data, lines, i, bounds, robot)
                  for i in range(model.ngeom) if i != floor)
    if len(boxes) > MAX_BOXES:
        _fail(path, f"{len(boxes)} boxes; scenarios are limited to {MAX_BOXES}")
    start, goal, goal_radius = _sites(path, model, data, lines)
    sc = Scenario(name=name or path.stem, path=path, bounds=bounds, boxes=boxes,
                  start=start, goal=goal, goal_radius=goal_radius,
                  robot_radius=robot.radius)
    if not check_placement:
        return sc
    _check_start_and_goal(path, sc, lines)
    if not check_reachable:
        return sc
    return dataclasses.replace(sc, shortest=_shortest_or_fail(path, sc))


def _check_static(path, model, lines) -> None:
    """Nothing in the arena moves: no joint, mocap body or actuator."""
    for b in range(1, model.nbody):
        if model.body_jntnum[b] > 0 or model.body_mocapid[b] >= 0:
            body = model.body(b).name or f"#{b}"
            _fail(path, f"body '{body}' can move (joint or mocap); scenario obstacles must "
                        f"be static", lines.get(("body", body)))
    if model.nu or model.njnt:
        _fail(path, "scenario has actuators or joints; it must hold a static arena only")


def _floor(path, model, data, lines) -> tuple[int, tuple[float, float, float, float]]:
    """The one floor plane's geom index and its bounds (xmin, ymin, xmax, ymax): horizontal,
    at z = 0, finite and within the arena limits."""
    planes = [i for i in range(model.ngeom) if model.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE]
    if not planes:
        _fail(path, "no floor: add a <geom type=\"plane\"> with a finite size")
    if len(planes) > 1:
        _fail(path, f"{len(planes)} planes; a scenario has exactly one floor plane")
    f = planes[0]
    fmat = data.geom_xmat[f].reshape(3, 3)
    fpos = [float(v) for v in data.geom_xpos[f]]  # Python floats: overflow gives inf, no warning
    fsize = [float(v) for v in model.geom_size[f]]
    label = _geom_label(model, f, lines)
    if not np.allclose(fmat, np.eye(3), atol=1e-9):
        _fail(path, f"floor {label} must be horizontal and aligned with the world axes")
    if abs(fpos[2]) > 1e-9:
        _fail(path, f"floor {label} must lie at z = 0 (it is at z = {fpos[2]:g})")
    if not (fsize[0] > 0 and fsize[1] > 0):
        _fail(path, f"floor {label} has an infinite size; give it a finite size "
                    f"(half-lengths in x and y)")
    bounds = (float(fpos[0] - fsize[0]), float(fpos[1] - fsize[1]),
              float(fpos[0] + fsize[0]), float(fpos[1] + fsize[1]))
    if not all(math.isfinite(v) for v in bounds):
        _fail(path, f"floor {label} position or size is not finite")
    if not (2 * fsize[0] <= MAX_ARENA and 2 * fsize[1] <= MAX_ARENA
            and abs(fpos[0]) <= 10 * MAX_ARENA and abs(fpos[1]) <= 10 * MAX_ARENA):
        _fail(path, f"floor {label} has half-sizes {fsize[0]:.4g} x {fsize[1]:.4g} m at "
                    f"({fpos[0]:.4g}, {fpos[1]:.4g}); arenas are limited to {MAX_ARENA:g} m "
                    f"a side within {10 * MAX_ARENA:g} m of the origin")
    return f, bounds


def _box(path, spec, model, data, lines, i, bounds, robot) -> Box:
    """Geom `i` as a Box: a finite, upright box that reaches below the robot's base, rises
    above its rangefinders and stands on (or at the edge of) the floor."""
    label = _geom_label(model, i, lines)
    gtype = mujoco.mjtGeom(model.geom_type[i]).name.replace("mjGEOM_", "").lower()
    if model.geom_type[i] != mujoco.mjtGeom.mjGEOM_BOX:
        _fail(path, f"{label} is a {gtype}; obstacles must be boxes")
    pos = data.geom_xpos[i]
    mat = data.geom_xmat[i].reshape(3, 3)
    size = model.geom_size[i]
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(mat))):
        _fail(path, f"{label} has a position or orientation that is not finite")
    if not np.all(np.isfinite(size)) or np.any(size <= 0):
        _fail(path, f"{label} has a size that is not positive and finite")
    if np.any(size > MAX_ARENA):
        _fail(path, f"{label} has a size of {size.max():.4g} m; box half-extents are "
                    f"limited to {MAX_ARENA:g} m")
    if abs(abs(mat[2, 2]) - 1.0) > 1e-6:
        _fail(path, f"{label} is tilted; boxes may only be rotated about the vertical axis")
    bottom, top = pos[2] - size[2], pos[2] + size[2]
    if bottom > robot.base_bottom:
        _fail(path, f"{label} floats {bottom:g} m above the floor; obstacles must reach "
                    f"below {robot.base_bottom:g} m so the robot cannot pass under them")
    if top < robot.sensor_height + 0.02:
        _fail(path, f"{label} is {top:g} m tall; obstacles must rise above the "
                    f"rangefinder plane at {robot.sensor_height:g} m (make them at "
                    f"least {robot.sensor_height + 0.02:g} m tall)")
    # The box's own x axis, in the floor plane; a flipped box (z down) is still upright.
    yaw = math.atan2(mat[1, 0], mat[0, 0])
    ex = abs(math.cos(yaw)) * size[0] + abs(math.sin(yaw)) * size[1]
    ey = abs(math.sin(yaw)) * size[0] + abs(math.cos(yaw)) * size[1]
    gap = math.hypot(max(bounds[0] - (pos[0] + ex), (pos[0] - ex) - bounds[2], 0.0),
                     max(bounds[1] - (pos[1] + ey), (pos[1] - ey) - bounds[3], 0.0))
    if gap > MAX_OUTSIDE:
        _fail(path, f"{label} stands {gap:.4g} m outside the floor; obstacles must stand "
                    f"on it (or touch its edge, as walls do)")
    return Box(name=model.geom(i).name or f"geom_{i}", center=(float(pos[0]), float(pos[1])),
               half=(float(size[0]), float(size[1])), yaw=float(yaw), top=float(top),
               wall=_is_wall(spec, model.geom(i).name))


def _check_start_and_goal(path, sc: Scenario, lines) -> None:
    """Start and goal are clear of boxes and the floor's edge, the start outside the goal."""
    start, goal = sc.start, sc.goal
    _check_placement(path, sc, "start", start[:2])
    _check_placement(path, sc, "goal", goal)
    if math.hypot(start[0] - goal[0], start[1] - goal[1]) <= sc.goal_radius:
        _fail(path, f"start ({start[0]:g}, {start[1]:g}) is inside the goal disc (radius "
                    f"{sc.goal_radius:g} m around ({goal[0]:g}, {goal[1]:g})): every episode "
                    f"would be over before it starts", lines.get(("site", "start")))


def _shortest_or_fail(path, sc: Scenario):
    """The shortest path from start to goal for the robot's disc (ScenarioError if none)."""
    from .planner import shortest_path

    plan = shortest_path(sc)
    if plan is None:
        _fail(path, f"goal is unreachable from start for the robot's disc (radius "
                    f"{sc.robot_radius:g} m + margin {sc.margin:g} m)")
    return plan


def _is_wall(spec, name: str) -> bool:
    """A wall is a box named wall* or of default class wall* (summaries and colours only)."""
    if not name:
        return False
    if name.lower().startswith("wall"):
        return True
    g = spec.geom(name)
    cls = getattr(getattr(g, "classname", None), "name", "") if g is not None else ""
    return cls.lower().startswith("wall")


def _sites(path, model, data, lines):
    def site(name):
        try:
            s = model.site(name)
        except KeyError:
            _fail(path, f"no <site name=\"{name}\">; a scenario needs a start and a goal site")
        if model.site_bodyid[s.id] != 0 and model.body_weldid[model.site_bodyid[s.id]] != 0:
            _fail(path, f"site '{name}' must be fixed to the world")
        return s

    s = site("start")
    g = site("goal")
    spos = data.site_xpos[s.id]
    smat = data.site_xmat[s.id].reshape(3, 3)
    gpos = data.site_xpos[g.id]
    for nm, v in (("start", spos), ("goal", gpos)):
        if not np.all(np.isfinite(v)):
            _fail(path, f"site '{nm}' position is not finite", lines.get(("site", nm)))
    if abs(smat[2, 2]) < 1 - 1e-6:
        _fail(path, "site 'start' is tilted; its heading is a rotation about z only",
              lines.get(("site", "start")))
    heading = math.atan2(smat[1, 0], smat[0, 0])
    radius = float(model.site_size[g.id][0])
    if not math.isfinite(radius) or radius < MIN_GOAL_RADIUS:
        _fail(path, f"goal radius {radius:g} m (the goal site's size) is below the "
                    f"{MIN_GOAL_RADIUS:g} m minimum", lines.get(("site", "goal")))
    return ((float(spos[0]), float(spos[1]), float(heading)),
            (float(gpos[0]), float(gpos[1])), radius)


def _check_placement(path, sc: Scenario, what: str, xy):
    need = sc.plan_radius
    if not point_in_rect(np.asarray(xy), sc.bounds, inset=need)[0]:
        _fail(path, f"{what} ({xy[0]:g}, {xy[1]:g}) is outside the arena for the robot's "
                    f"footprint (it must be {need:g} m inside the floor's edge)")
    if sc.boxes:
        d = sc.box_set().signed_distance(xy)
        i = int(np.argmin(d))
        if d[i] < need:
            where = "inside" if d[i] < 0 else f"{d[i]:.3f} m from"
            _fail(path, f"{what} ({xy[0]:g}, {xy[1]:g}) is {where} box '{sc.boxes[i].name}'; "
                        f"it must be at least {need:g} m away (robot radius "
                        f"{sc.robot_radius:g} + margin {sc.margin:g})")


# --------------------------------------------------------------------------- copies

_FILE_ATTRS = ("file", "fileback", "filedown", "filefront", "fileleft", "fileright", "fileup")


def self_contained_text(scenario: str | Path) -> bytes:
    """The bytes of a scenario file that loads the same from any folder (a run keeps it).

    A file that refers to no other file is returned as it is.  Otherwise every <include>
    is inlined (as MuJoCo does: the included file's <mujoco> children replace the
    element; paths relative to the main file's folder) and every other file reference
    (textures, meshes, height fields) is made an absolute path.  The file must have
    passed load_scenario (its includes and sizes are checked there).
    """
    path = resolve(scenario)
    raw = _read_text(path).encode("utf-8")
    root = _parse_xml(path, raw.decode("utf-8"))
    if not any(k in _FILE_ATTRS for el in root.iter() for k in el.attrib):
        return raw
    main_dir = path.resolve().parent
    stack = [root]
    inlined = 0
    while stack:  # inline includes (an inlined element is looked at again), no recursion
        el = stack.pop()
        i = 0
        while i < len(el):
            child = el[i]
            if child.tag == "include":
                inlined += 1
                sub = _read_include(path, main_dir, child.get("file"),
                                    0 if inlined < 1000 else MAX_INCLUDE_DEPTH)[0]
                el[i:i + 1] = list(sub)
                continue
            stack.append(child)
            i += 1
    dirs = {}
    for c in root.iter("compiler"):
        for k in ("assetdir", "meshdir", "texturedir"):
            if c.get(k) is not None:
                dirs[k] = c.get(k)
    for el in root.iter():
        kind = "texturedir" if el.tag == "texture" else "meshdir"
        base = main_dir / dirs.get(kind, dirs.get("assetdir", ""))
        for k in _FILE_ATTRS:
            v = el.get(k)
            if v is not None and el.tag != "include" and not Path(v).is_absolute():
                el.set(k, str((base / v).resolve()))
    text = ET.tostring(root, encoding="unicode")
    return (f"<!-- self-contained copy of {path.name}: includes inlined, file references "
            f"absolute -->\n{text}\n").encode("utf-8")


# --------------------------------------------------------------------------- writing

def scenario_xml(name: str, bounds, obstacles, start, goal, goal_radius, *,
                 wall_thickness: float = 0.1, height: float = 0.5,
                 comment: str | None = None) -> str:
    """MJCF text of a scenario in the shipped style: walls around the floor, box obstacles.

    obstacles: iterable of (name, (cx, cy), (hx, hy), yaw_degrees).
    start: (x, y, heading_degrees); goal: (x, y).
    """
    xmin, ymin, xmax, ymax = bounds
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    hx, hy = (xmax - xmin) / 2, (ymax - ymin) / 2
    t = wall_thickness / 2
    h = height / 2

    def f(v):
        return f"{v:.6g}"

    out = ["<!--"] if comment else []
    if comment:
        out += [f"  {line}".rstrip() for line in comment.strip().splitlines()] + ["-->"]
    out += [
        f'<mujoco model={quoteattr(str(name))}>',
        "  <default>",
        '    <default class="wall">',
        '      <geom type="box" rgba="0.55 0.57 0.62 1"/>',
        "    </default>",
        '    <default class="obstacle">',
        '      <geom type="box" rgba="0.78 0.22 0.2 1"/>',
        "    </default>",
        "  </default>",
        "",
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" width="512" height="512"',
        '             rgb1="0.92 0.92 0.9" rgb2="0.85 0.85 0.83"/>',
        '    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>',
        "  </asset>",
        "",
        "  <worldbody>",
        f'    <light name="sun" pos="{f(cx)} {f(cy)} 8" dir="0 0 -1" directional="true"/>',
        f'    <geom name="floor" type="plane" pos="{f(cx)} {f(cy)} 0" size="{f(hx)} {f(hy)} 0.05"'
        ' material="grid"/>',
        f'    <geom name="wall_south" class="wall" pos="{f(cx)} {f(ymin - t)} {f(h)}"'
        f' size="{f(hx + 2 * t)} {f(t)} {f(h)}"/>',
        f'    <geom name="wall_north" class="wall" pos="{f(cx)} {f(ymax + t)} {f(h)}"'
        f' size="{f(hx + 2 * t)} {f(t)} {f(h)}"/>',
        f'    <geom name="wall_west" class="wall" pos="{f(xmin - t)} {f(cy)} {f(h)}"'
        f' size="{f(t)} {f(hy)} {f(h)}"/>',
        f'    <geom name="wall_east" class="wall" pos="{f(xmax + t)} {f(cy)} {f(h)}"'
        f' size="{f(t)} {f(hy)} {f(h)}"/>',
        "",
    ]
    for oname, (ox, oy), (ohx, ohy), yaw_deg in obstacles:
        yaw_attr = f' euler="0 0 {f(yaw_deg)}"' if abs(yaw_deg) > 1e-12 else ""
        out.append(f'    <geom name="{oname}" class="obstacle" pos="{f(ox)} {f(oy)} {f(h)}"'
                   f' size="{f(ohx)} {f(ohy)} {f(h)}"{yaw_attr}/>')
    out += [
        "",
        f'    <site name="start" pos="{f(start[0])} {f(start[1])} 0" euler="0 0 {f(start[2])}"'
        ' type="box" size="0.12 0.12 0.005" rgba="0.1 0.3 0.95 1"/>',
        f'    <site name="goal" pos="{f(goal[0])} {f(goal[1])} 0" size="{f(goal_radius)} 0.005"'
        ' type="cylinder" rgba="0.1 0.8 0.2 0.6"/>',
        "  </worldbody>",
        "</mujoco>",
        "",
    ]
    return "\n".join(out)
