"""Random scenarios that are reachable by construction.

The generator first draws a start, a goal and a random corridor between them (a polyline
through a few random waypoints), then drops boxes at random, rejecting any box that comes
within `clearance` + the robot's planning radius of the corridor.  The corridor therefore
stays free and the goal is reachable; the planner confirms it before the file is written.
The same seed and arguments always give the same file.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import QoselmError
from .geometry import BoxSet
from .robot import robot_info
from .scenario import MAX_BOXES, PLAN_MARGIN, scenario_xml


class GenerationError(QoselmError, ValueError):
    """The requested scenario cannot be generated (one-line message)."""


def generate(n_obstacles: int, seed: int, arena=(10.0, 10.0), clearance: float = 0.3,
             size_range=(0.2, 0.8), goal_radius: float = 0.3, n_waypoints: int = 2,
             name: str | None = None, max_tries: int = 20000) -> str:
    """MJCF text of a random, reachable scenario.

    n_obstacles boxes with half-extents uniform in size_range, any yaw; start and goal in
    opposite corners' regions; a corridor of half-width (robot radius + margin + clearance)
    through n_waypoints random interior points is kept free.
    """
    from .planner import plan

    if not isinstance(n_obstacles, (int, np.integer)) or not 0 <= n_obstacles <= MAX_BOXES:
        raise GenerationError(f"--obstacles must be an integer in 0..{MAX_BOXES}, "
                              f"got {n_obstacles!r}")
    w, h = (float(v) for v in arena)
    if not (math.isfinite(w) and math.isfinite(h) and 2.0 <= w <= 200 and 2.0 <= h <= 200):
        raise GenerationError(f"--arena must be two sizes between 2 and 200 m, got {w:g} {h:g}")
    if not (math.isfinite(clearance) and clearance >= 0):
        raise GenerationError(f"--clearance must be a non-negative distance, got {clearance!r}")
    lo, hi = size_range
    if not (0 < lo <= hi):
        raise GenerationError(f"size range must satisfy 0 < min <= max, got {lo!r}, {hi!r}")

    rng = np.random.default_rng(seed)
    robot = robot_info()
    r_plan = robot.radius + PLAN_MARGIN
    keep_out = r_plan + clearance
    edge = r_plan + 0.3

    # Start in the lower-left quarter, goal in the upper-right quarter (or swapped).
    start = np.array([rng.uniform(edge, max(edge, w * 0.25)), rng.uniform(edge, max(edge, h * 0.25))])
    goal = np.array([rng.uniform(min(w - edge, w * 0.75), w - edge),
                     rng.uniform(min(h - edge, h * 0.75), h - edge)])
    if rng.random() < 0.5:
        start, goal = goal, start
    heading = math.degrees(math.atan2(*(goal - start)[::-1]))
    heading = round(heading + rng.uniform(-30, 30), 1)

    way = [start] + [np.array([rng.uniform(edge, w - edge), rng.uniform(edge, h - edge)])
                     for _ in range(n_waypoints)] + [goal]
    way = np.array(way)
    # Order the interior waypoints along the start->goal direction to avoid loops.
    axis = (goal - start) / np.hypot(*(goal - start))
    inner = way[1:-1]
    inner = inner[np.argsort((inner - start) @ axis)]
    way = np.concatenate([start[None], inner, goal[None]])
    samples = []
    for a, b in zip(way[:-1], way[1:]):
        n = max(2, int(math.ceil(np.hypot(*(b - a)) / 0.05)))
        t = np.linspace(0, 1, n)[:, None]
        samples.append(a + t * (b - a))
    samples = np.concatenate(samples)

    boxes = []
    tries = 0
    while len(boxes) < n_obstacles:
        tries += 1
        if tries > max_tries:
            raise GenerationError(
                f"could only place {len(boxes)} of {n_obstacles} obstacles in a {w:g} x {h:g} m "
                f"arena with clearance {clearance:g} m; use fewer obstacles or a larger arena")
        half = rng.uniform(lo, hi, 2)
        yaw = float(rng.choice([0.0, rng.uniform(-90, 90)]))
        c = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        bs = BoxSet([c], [half], [math.radians(yaw)])
        d_corr = _min_box_distance(bs, samples)
        if d_corr < keep_out:
            continue
        # Stay clear of start and goal (also for the robot turning on the spot).
        if _min_box_distance(bs, np.stack([start, goal])) < keep_out + 0.2:
            continue
        # Keep boxes inside the floor.
        corners = _corners(c, half, math.radians(yaw))
        if corners[:, 0].min() < 0 or corners[:, 1].min() < 0 or corners[:, 0].max() > w \
                or corners[:, 1].max() > h:
            continue
        boxes.append((f"obstacle_{len(boxes) + 1:02d}", (round(float(c[0]), 3), round(float(c[1]), 3)),
                      (round(float(half[0]), 3), round(float(half[1]), 3)), round(yaw, 2)))

    box_geo = [((bx, by), (hx, hy), math.radians(yaw)) for _, (bx, by), (hx, hy), yaw in boxes]
    bounds = (0.0, 0.0, w, h)
    start_r = (round(float(start[0]), 3), round(float(start[1]), 3))
    goal_r = (round(float(goal[0]), 3), round(float(goal[1]), 3))
    if plan(bounds, box_geo, start_r, goal_r, goal_radius, r_plan) is None:
        raise GenerationError("internal error: generated scenario is not reachable")
    name = name or f"random_n{n_obstacles}_s{seed}"
    comment = (f"Random scenario: {n_obstacles} boxes, seed {seed}, arena {w:g} x {h:g} m, "
               f"clearance {clearance:g} m.\nWritten by `qoselm-mj scenario new`; edit freely.")
    return scenario_xml(name, bounds, boxes, (*start_r, heading), goal_r, goal_radius,
                        comment=comment)


def _min_box_distance(bs: BoxSet, points) -> float:
    """Smallest distance from a single box to any of the points."""
    c = bs.centers[0]
    hx, hy = bs.halves[0]
    yaw = bs.yaws[0]
    d = np.asarray(points) - c
    cs, sn = math.cos(yaw), math.sin(yaw)
    qx = np.abs(d[:, 0] * cs + d[:, 1] * sn) - hx
    qy = np.abs(-d[:, 0] * sn + d[:, 1] * cs) - hy
    out = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
    return float(out.min())


def _corners(c, half, yaw):
    cs, sn = math.cos(yaw), math.sin(yaw)
    pts = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half
    return pts @ np.array([[cs, -sn], [sn, cs]]).T + c
