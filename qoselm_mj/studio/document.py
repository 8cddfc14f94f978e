"""The arena as the studio's page edits it: a small JSON state, checked, planned, and
turned back into the scenario file's bytes through the byte-preserving edits of
`qoselm-mj scenario edit` (`world.editing.ScenarioEditor`).

The state is absolute (every box, the start and the goal, as the page shows them), so
undo and redo live in the page and any state can be saved: the bytes are always the file
as opened plus the edits that turn its content into the state.  A box, start or goal the
page did not change produces no edit, so an unchanged arena saves byte-identical.

    {"boxes": [{"name": "crate", "x": 4, "y": 6, "hx": 0.5, "hy": 0.3, "yaw": 30,
                "height": 0.5}, ...],
     "start": {"x": 1, "y": 1, "heading": 45},     # degrees
     "goal":  {"x": 9, "y": 9, "r": 0.3}}
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import QoselmError
from ..world.editing import EditError, ScenarioEditor, check_name
from ..world.geometry import BoxSet, point_in_rect
from ..world.planner import plan
from ..world.scenario import (MAX_ARENA, MAX_BOXES, MAX_OUTSIDE, MIN_GOAL_RADIUS, Scenario,
                              ScenarioError, load_scenario)

# A coordinate the page may send: the arenas' own limit (10 x MAX_ARENA from the origin).
MAX_COORD = 10 * MAX_ARENA
_FILE_REF = re.compile(rb"<include\b|\bfile(back|down|front|left|right|up)?\s*=")


class StudioError(QoselmError, ValueError):
    """A request the studio refuses; str(error) is the one line the page shows."""


@dataclass
class Document:
    """The scenario file as the studio opened it: its bytes, its checked content, which
    of its boxes the editor can edit, and that content as a page state."""

    path: Path
    data: bytes
    scenario: Scenario
    locked: dict  # name -> why the editor cannot edit it (a box in a <body>, unnamed, ...)
    state: dict

    @classmethod
    def open(cls, path, data: bytes | None = None) -> "Document":
        path = Path(path)
        if data is None:
            data = ScenarioEditor(path).data
        ed = ScenarioEditor.from_bytes(path, data)
        with scratch_file(path, data) as tmp:
            try:
                sc = load_scenario(tmp, name=path.stem)
            except ScenarioError:
                # A file whose start or goal breaks the rules opens (the page shows where);
                # one MuJoCo or the floor and box rules refuse does not.
                try:
                    sc = load_scenario(tmp, name=path.stem, check_reachable=False,
                                       check_placement=False)
                except ScenarioError as e:
                    raise ScenarioError(str(e).replace(str(tmp), str(path))) from None
        sc = _renamed(sc, path)
        locked = {}
        for b in sc.boxes:
            why = ed.editable(b.name)
            if why is not None:
                locked[b.name] = why.split(": ", 1)[-1]
        for site in ("start", "goal"):
            why = ed.editable(site)
            if why is not None:
                locked[site] = why.split(": ", 1)[-1]
        return cls(path, bytes(data), sc, locked, state_of(sc))

    def info(self) -> dict:
        """What the page needs beside the state: the floor, the robot, the limits."""
        sc = self.scenario
        return {"name": sc.name, "file": str(self.path), "bounds": list(sc.bounds),
                "robot_radius": sc.robot_radius, "margin": sc.margin,
                "plan_radius": sc.plan_radius, "max_boxes": MAX_BOXES,
                "min_goal_radius": MIN_GOAL_RADIUS,
                "walls": [b.name for b in sc.boxes if b.wall],
                "locked": self.locked}

    # -- state -> bytes ----------------------------------------------------------------

    def edited_bytes(self, state: dict) -> bytes:
        """The file's bytes with the edits that turn its content into `state` (a state
        checked by parse_state); the bytes as opened when nothing changed."""
        ed = ScenarioEditor.from_bytes(self.path, self.data)
        base = {b["name"]: b for b in self.state["boxes"]}
        now = {b["name"]: b for b in state["boxes"]}
        try:
            for name, b0 in base.items():
                b = now.get(name)
                if b is None:
                    self._editable(name, "deleted")
                    ed.remove(name)
                    continue
                moved = (b["x"], b["y"]) != (b0["x"], b0["y"])
                turned = b["yaw"] != b0["yaw"]
                sized = (b["hx"], b["hy"]) != (b0["hx"], b0["hy"])
                if moved or turned or sized:
                    self._editable(name, "changed")
                if moved:
                    ed.move(name, b["x"], b["y"])
                if turned:
                    ed.rotate(name, b["yaw"])
                if sized:
                    ed.resize(name, b["hx"], b["hy"])
            for name, b in now.items():
                if name not in base:
                    ed.add_box(name, b["x"], b["y"], b["hx"], b["hy"], yaw=b["yaw"],
                               height=b["height"])
            s0, s = self.state["start"], state["start"]
            if (s["x"], s["y"]) != (s0["x"], s0["y"]):
                self._editable("start", "moved")
                ed.move("start", s["x"], s["y"],
                        yaw=s["heading"] if s["heading"] != s0["heading"] else None)
            elif s["heading"] != s0["heading"]:
                self._editable("start", "turned")
                ed.rotate("start", s["heading"])
            g0, g = self.state["goal"], state["goal"]
            if (g["x"], g["y"]) != (g0["x"], g0["y"]):
                self._editable("goal", "moved")
                ed.move("goal", g["x"], g["y"])
            if g["r"] != g0["r"]:
                self._editable("goal", "resized")
                ed.resize("goal", radius=g["r"])
        except EditError as e:
            raise StudioError(str(e)) from None
        return ed.data

    def _editable(self, name, what):
        if name in self.locked:
            raise StudioError(f"'{name}' cannot be {what} here: {self.locked[name]}")

    def check(self, data: bytes, path=...) -> tuple[Scenario | None, str]:
        """`scenario check` on edited bytes: (the scenario, its summary) or (None, the
        error), naming the opened file.  path: the planner's shortest path on this arena
        (None: unreachable) when the caller has it, so the live check plans once."""
        with scratch_file(self.path, data) as tmp:
            try:
                sc = load_scenario(tmp, name=self.path.stem, check_reachable=path is ...)
            except ScenarioError as e:
                return None, " ".join(str(e).replace(str(tmp), str(self.path)).split())
        sc = _renamed(sc, self.path)
        if path is None:
            return None, (f"{self.path}: goal is unreachable from start for the robot's disc "
                          f"(radius {sc.robot_radius:g} m + margin {sc.margin:g} m)")
        if path is not ...:
            sc = replace(sc, shortest=path)
        return sc, sc.summary()


def _renamed(sc: Scenario, path: Path) -> Scenario:
    """`sc` as read from the file at `path` (it was loaded from a scratch copy)."""
    return replace(sc, path=Path(path))


class scratch_file:
    """The bytes as a temporary scenario file, for load_scenario (MuJoCo reads files).

    A file that refers to no other file is checked in a private temporary folder; one
    with <include>s or asset files is written beside the original (hidden, removed at
    once), as `scenario edit` does, so its references resolve."""

    def __init__(self, path: Path, data: bytes):
        self.path, self.data = Path(path), data
        self.dir = None
        self.tmp = None

    def __enter__(self) -> Path:
        if _FILE_REF.search(self.data):
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".studio.xml",
                                       dir=Path(os.path.realpath(self.path)).parent)
        else:
            self.dir = tempfile.mkdtemp(prefix="qoselm-studio-")
            fd, tmp = tempfile.mkstemp(suffix=".xml", dir=self.dir)
        self.tmp = Path(tmp)
        with os.fdopen(fd, "wb") as f:
            f.write(self.data)
        return self.tmp

    def __exit__(self, *exc):
        if self.tmp is not None and self.tmp.exists():
            self.tmp.unlink()
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
        return False


# --------------------------------------------------------------------------- the state

def state_of(sc: Scenario) -> dict:
    """A scenario's content as a page state (lengths in m, angles in degrees)."""
    return {
        "boxes": [{"name": b.name, "x": b.center[0], "y": b.center[1], "hx": b.half[0],
                   "hy": b.half[1], "yaw": math.degrees(b.yaw), "height": b.top}
                  for b in sc.boxes],
        "start": {"x": sc.start[0], "y": sc.start[1], "heading": math.degrees(sc.start[2])},
        "goal": {"x": sc.goal[0], "y": sc.goal[1], "r": sc.goal_radius},
    }


def _number(v, where, lo=-MAX_COORD, hi=MAX_COORD, positive=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise StudioError(f"{where} must be a finite number, got {str(v)[:40]!r}")
    v = float(v)
    if positive and v <= 0:
        raise StudioError(f"{where} must be positive, got {v:g}")
    if not lo <= v <= hi:
        raise StudioError(f"{where} = {v:g} is out of range ({lo:g} to {hi:g})")
    return v


def _fields(obj, where, keys):
    if not isinstance(obj, dict):
        raise StudioError(f"{where} must be an object")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise StudioError(f"{where} lacks {', '.join(missing)}")
    return obj


def parse_state(obj) -> dict:
    """A state from the page, checked (types, finite numbers, names, the box limit);
    StudioError naming the field otherwise.  The scenario's rules are not applied here:
    a state that breaks them is still a state the page can show (see problems())."""
    _fields(obj, "state", ("boxes", "start", "goal"))
    boxes = obj["boxes"]
    if not isinstance(boxes, list):
        raise StudioError("state.boxes must be a list")
    if len(boxes) > MAX_BOXES:
        raise StudioError(f"{len(boxes)} boxes; scenarios are limited to {MAX_BOXES}")
    out, seen = [], set()
    for i, b in enumerate(boxes):
        w = f"box {i + 1}"
        _fields(b, w, ("name", "x", "y", "hx", "hy", "yaw"))
        try:
            name = check_name(b["name"])
        except EditError as e:
            raise StudioError(f"{w}: {e}") from None
        if name in seen:
            raise StudioError(f"{w}: the name '{name}' is used twice")
        seen.add(name)
        w = f"box '{name}'"
        out.append({"name": name, "x": _number(b["x"], f"{w} x"),
                    "y": _number(b["y"], f"{w} y"),
                    "hx": _number(b["hx"], f"{w} hx", 0, MAX_ARENA, positive=True),
                    "hy": _number(b["hy"], f"{w} hy", 0, MAX_ARENA, positive=True),
                    "yaw": _number(b["yaw"], f"{w} yaw", -1e4, 1e4),
                    "height": _number(b.get("height", 0.5), f"{w} height", 0, MAX_ARENA,
                                      positive=True)})
    s = _fields(obj["start"], "start", ("x", "y", "heading"))
    g = _fields(obj["goal"], "goal", ("x", "y", "r"))
    return {"boxes": out,
            "start": {"x": _number(s["x"], "start x"), "y": _number(s["y"], "start y"),
                      "heading": _number(s["heading"], "start heading", -1e4, 1e4)},
            "goal": {"x": _number(g["x"], "goal x"), "y": _number(g["y"], "goal y"),
                     "r": _number(g["r"], "goal radius", 0, MAX_ARENA, positive=True)}}


# --------------------------------------------------------------------------- live checks

def _box_tuples(state):
    return [((b["x"], b["y"]), (b["hx"], b["hy"]), math.radians(b["yaw"]))
            for b in state["boxes"]]


def shortest(state: dict, info: dict):
    """The planner's exact shortest path for a state (world.planner.plan, as `scenario
    check` computes it), or None when the goal cannot be reached."""
    s, g = state["start"], state["goal"]
    return plan(info["bounds"], _box_tuples(state), (s["x"], s["y"]), (g["x"], g["y"]),
                g["r"], info["plan_radius"])


def problems(state: dict, info: dict, path) -> list[dict]:
    """Every place where a state breaks the rules of `scenario check` (world.scenario),
    each as {"what": a box's name, "start" or "goal", "message": one line}; the page marks
    them.  load_scenario stops at the first; this lists them all, and the page also shows
    load_scenario's own verdict on the edited file."""
    out = []
    xmin, ymin, xmax, ymax = info["bounds"]
    need = info["plan_radius"]
    for b in state["boxes"]:
        yaw = math.radians(b["yaw"])
        ex = abs(math.cos(yaw)) * b["hx"] + abs(math.sin(yaw)) * b["hy"]
        ey = abs(math.sin(yaw)) * b["hx"] + abs(math.cos(yaw)) * b["hy"]
        gap = math.hypot(max(xmin - (b["x"] + ex), (b["x"] - ex) - xmax, 0.0),
                         max(ymin - (b["y"] + ey), (b["y"] - ey) - ymax, 0.0))
        if gap > MAX_OUTSIDE:
            out.append({"what": b["name"], "message": f"box '{b['name']}' stands {gap:.2f} m "
                        f"outside the floor; obstacles must stand on it"})
    boxes = state["boxes"]
    bs = BoxSet([(b["x"], b["y"]) for b in boxes], [(b["hx"], b["hy"]) for b in boxes],
                [math.radians(b["yaw"]) for b in boxes]) if boxes else None
    for what in ("start", "goal"):
        p = state[what]
        xy = (p["x"], p["y"])
        if not point_in_rect(np.asarray(xy), info["bounds"], inset=need)[0]:
            out.append({"what": what, "message": f"{what} ({xy[0]:.2f}, {xy[1]:.2f}) is outside "
                        f"the arena for the robot's footprint (it must be {need:g} m inside "
                        f"the floor's edge)"})
        if bs is not None:
            d = bs.signed_distance(xy)
            for i in np.flatnonzero(d < need):
                where = "inside" if d[i] < 0 else f"{d[i]:.3f} m from"
                out.append({"what": what, "box": boxes[i]["name"],
                            "message": f"{what} is {where} box '{boxes[i]['name']}'; it must "
                                       f"be at least {need:g} m away"})
    s, g = state["start"], state["goal"]
    if math.hypot(s["x"] - g["x"], s["y"] - g["y"]) <= g["r"]:
        out.append({"what": "start", "message": "start is inside the goal disc: every episode "
                                                "would be over before it starts"})
    if g["r"] < MIN_GOAL_RADIUS:
        out.append({"what": "goal", "message": f"goal radius {g['r']:g} m is below the "
                                               f"{MIN_GOAL_RADIUS:g} m minimum"})
    if path is None:
        out.append({"what": "goal", "message": f"goal is unreachable from start for the "
                    f"robot's disc (radius {info['robot_radius']:g} m + margin "
                    f"{info['margin']:g} m)"})
    return out
