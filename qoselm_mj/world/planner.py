"""Exact shortest collision-free path for the robot's disc: a reduced visibility graph.

The robot is a disc of radius r (robot radius + margin).  Growing every box by r turns the
problem into the shortest path of a point among rounded rectangles; each rounded corner is
replaced by the circumscribed polygon of its arc (`geometry.inflated_box_polygon`), so the
result is collision-free and at most about 0.3 % longer than the exact rounded-corner path.

A shortest path among convex polygons bends only at polygon vertices and leaves each
vertex along a line tangent to its polygon, so the graph keeps only tangent segments
(bitangents between polygons, tangents from start and goal, and polygon sides), drops
vertices that lie inside another polygon or outside the arena, checks each segment
against every polygon (Cyrus-Beck clipping), and solves it with scipy's Dijkstra.

The goal is a disc of the scenario's goal radius: the path ends on its edge, reached from its last
bend straight toward the centre (the shortest way into a disc from a point that sees it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .geometry import ARC_STEP, inflated_box_polygon, point_in_rect, polygon_halfplanes

_TOL = 1e-7  # metres: touching a polygon's boundary is allowed, entering it is not


@dataclass(frozen=True)
class PlannedPath:
    """A shortest path: its length (m) and its waypoints (K, 2) from start to the goal disc."""

    length: float
    waypoints: np.ndarray
    radius: float

    def __len__(self):
        return len(self.waypoints)


def shortest_path(scenario, radius: float | None = None, arc_step: float = ARC_STEP):
    """Shortest path for a scenario (robot radius + margin by default), or None if unreachable."""
    r = scenario.plan_radius if radius is None else float(radius)
    boxes = [(b.center, b.half, b.yaw) for b in scenario.boxes]
    return plan(scenario.bounds, boxes, scenario.start[:2], scenario.goal,
                scenario.goal_radius, r, arc_step)


def plan(bounds, boxes, start, goal, goal_radius, radius, arc_step=ARC_STEP):
    """Shortest path from `start` into the disc (goal, goal_radius) for a disc of `radius`.

    bounds: (xmin, ymin, xmax, ymax) the disc must stay inside; boxes: iterable of
    (center, half, yaw).  Returns a PlannedPath or None when the goal cannot be reached.
    """
    start = np.asarray(start, float)
    goal = np.asarray(goal, float)
    if np.hypot(*(goal - start)) <= goal_radius:
        return PlannedPath(0.0, np.stack([start]), radius)

    polys = [inflated_box_polygon(c, h, y, radius, arc_step) for c, h, y in boxes]
    halfplanes = [polygon_halfplanes(p) for p in polys]
    if _inside_any(np.stack([start, goal]), halfplanes, skip=None).any():
        return None
    if not (point_in_rect(start, bounds, radius - _TOL)[0]
            and point_in_rect(goal, bounds, radius - _TOL)[0]):
        return None
    g = _VisibilityGraph(bounds, polys, goal, goal_radius, radius, start[None], halfplanes)
    nodes, graph, entry, sink = g.nodes, g.graph, g.entry, g.sink
    dist, pred = dijkstra(graph, directed=False, indices=0, return_predecessors=True)
    if not np.isfinite(dist[sink]):
        return None
    order = [int(pred[sink])]
    while order[-1] != 0:
        order.append(int(pred[order[-1]]))
    order = order[::-1]
    pts = np.concatenate([nodes[order], entry[order[-1]][None]])
    return PlannedPath(float(dist[sink]), pts, radius)


class _VisibilityGraph:
    """The reduced visibility graph among the grown boxes: nodes are the `sources` (points
    with no polygon, e.g. the start), then the polygon vertices in free space; the goal disc
    is the sink `n` reached along the radial segment to its nearest disc point."""

    def __init__(self, bounds, polys, goal, goal_radius, radius, sources, halfplanes=None):
        sources = np.asarray(sources, float).reshape(-1, 2)
        ns = len(sources)
        if halfplanes is None:
            halfplanes = [polygon_halfplanes(p) for p in polys]
        # Nodes: the sources, then polygon vertices that lie in free space; the goal disc is a
        # sink reached from any node along the radial segment to its nearest disc point.
        if polys:
            sizes = np.array([len(p) for p in polys])
            first = np.cumsum(sizes) - sizes
            verts = np.concatenate(polys)
            owner = np.repeat(np.arange(len(polys)), sizes)
            local = np.arange(len(verts)) - first[owner]
            base = first[owner]
            # Each vertex's neighbours on its polygon (what np.roll by +-1 gives per polygon).
            prev = verts[base + (local - 1) % sizes[owner]]
            nxt = verts[base + (local + 1) % sizes[owner]]
            keep = point_in_rect(verts, bounds, radius - _TOL)
            keep &= ~_inside_any(verts, halfplanes, skip=owner)
            verts, owner, prev, nxt = verts[keep], owner[keep], prev[keep], nxt[keep]
        else:
            verts = np.zeros((0, 2))
            owner = np.zeros(0, int)
            prev = nxt = verts
        nodes = np.concatenate([sources, verts])
        n = len(nodes)
        # A source has no polygon: every direction is "tangent" there.
        node_prev = np.concatenate([sources, prev])
        node_next = np.concatenate([sources, nxt])
        node_owner = np.concatenate([np.full(ns, -1), owner])

        aabbs = np.array([[p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()]
                          for p in polys]) if polys else np.zeros((0, 4))

        rows, cols, weights = [], [], []
        tangent = _TangentTest(nodes, node_prev, node_next, node_owner >= 0)
        chunk = max(1, 250_000 // max(n, 1))
        for i0 in range(0, n, chunk):
            i1 = min(n, i0 + chunk)
            ii, jj = tangent.pairs(i0, i1)
            if not len(ii):
                continue
            a, b = nodes[ii], nodes[jj]
            free = _segments_free(a, b, halfplanes, aabbs)
            ii, jj, a, b = ii[free], jj[free], a[free], b[free]
            rows.append(ii)
            cols.append(jj)
            weights.append(np.maximum(np.hypot(*(b - a).T), 1e-12))
        # Sink edges: from each node straight toward the goal centre to the disc's edge (the
        # shortest way into a disc from a point that sees it); a shortest path into the disc
        # ends with such a segment from its last bend.
        entry, to_goal = _disc_entries(nodes, goal, goal_radius)
        free = _segments_free(nodes, entry, halfplanes, aabbs)
        sink = n
        rows.append(np.flatnonzero(free))
        cols.append(np.full(int(free.sum()), sink))
        weights.append(np.maximum(to_goal[free], 1e-12))
        rows = np.concatenate(rows)
        cols = np.concatenate(cols)
        weights = np.concatenate(weights)
        graph = coo_matrix((weights, (rows, cols)), shape=(n + 1, n + 1)).tocsr()
        self.nodes, self.graph, self.entry, self.sink = nodes, graph, entry, sink
        self.halfplanes, self.aabbs, self.n_sources = halfplanes, aabbs, ns


class DistanceField:
    """The shortest-path distance from a point to the goal disc (the geodesic distance).

    Exact at any point q: straight into the goal disc if that segment is free, else the
    minimum over the visibility graph's vertices v that q sees of |q - v| + (v's shortest
    distance to the goal), the vertices' distances coming from one Dijkstra run from the
    goal.  Read bilinearly from a grid of `resolution` whose corner values are computed
    when first needed (an episode touches a few hundred); where a corner lies inside a
    grown box the point itself is evaluated exactly.
    """

    def __init__(self, scenario, radius: float | None = None, resolution: float = 0.1,
                 arc_step: float = ARC_STEP):
        from .robot import robot_info

        r = robot_info().radius if radius is None else float(radius)
        boxes = [(b.center, b.half, b.yaw) for b in scenario.boxes]
        self.polys = [inflated_box_polygon(c, h, y, r, arc_step) for c, h, y in boxes]
        self.goal = np.asarray(scenario.goal, float)
        self.goal_radius = float(scenario.goal_radius)
        self.bounds = scenario.bounds
        self.radius = r
        g = _VisibilityGraph(scenario.bounds, self.polys, self.goal, self.goal_radius, r,
                             np.zeros((0, 2)))
        d = dijkstra(g.graph, directed=False, indices=g.sink)[:g.sink]
        seen = np.isfinite(d)
        self.verts, self.d_verts = g.nodes[seen], d[seen]
        self.halfplanes, self.aabbs = g.halfplanes, g.aabbs
        self.step = float(resolution)
        xmin, ymin, xmax, ymax = scenario.bounds
        self.x0, self.y0 = float(xmin), float(ymin)
        self.nx = int(np.ceil((xmax - xmin) / self.step)) + 1
        self.ny = int(np.ceil((ymax - ymin) / self.step)) + 1
        self.grid = np.full((self.ny, self.nx), np.nan)  # nan: not computed yet

    def exact(self, points) -> np.ndarray:
        """Geodesic distance of each point (K, 2); inf inside a grown box or off the floor."""
        q = np.atleast_2d(np.asarray(points, float))
        out = np.full(len(q), np.inf)
        idx = np.flatnonzero(self._holds(q))
        if not len(idx):
            return out
        entry, to_goal = _disc_entries(q[idx], self.goal, self.goal_radius)
        direct = _segments_free(q[idx], entry, self.halfplanes, self.aabbs)
        out[idx[direct]] = to_goal[direct]
        rest = idx[~direct]
        nv = len(self.verts)
        if len(rest) and nv:
            a = np.repeat(q[rest], nv, axis=0)
            b = np.tile(self.verts, (len(rest), 1))
            free = _segments_free(a, b, self.halfplanes, self.aabbs)
            cost = np.where(free, np.hypot(*(b - a).T) + np.tile(self.d_verts, len(rest)), np.inf)
            out[rest] = cost.reshape(len(rest), nv).min(axis=1)
        return out

    def __call__(self, x: float, y: float) -> float:
        fx = min(max((x - self.x0) / self.step, 0.0), self.nx - 1.000001)
        fy = min(max((y - self.y0) / self.step, 0.0), self.ny - 1.000001)
        j, i = int(fx), int(fy)
        v = self.grid[i:i + 2, j:j + 2]
        if np.isnan(v).any():
            corners = np.array([[self.x0 + (j + dj) * self.step, self.y0 + (i + di) * self.step]
                                for di in (0, 1) for dj in (0, 1)])
            self.grid[i:i + 2, j:j + 2] = self.exact(corners).reshape(2, 2)
            v = self.grid[i:i + 2, j:j + 2]
        if not np.isfinite(v).all():
            return float(self.exact([(x, y)])[0])
        tx, ty = fx - j, fy - i
        return float((1 - ty) * ((1 - tx) * v[0, 0] + tx * v[0, 1])
                     + ty * ((1 - tx) * v[1, 0] + tx * v[1, 1]))


    def continued(self, x: float, y: float) -> float:
        """The distance field read at (x, y) (`__call__`), continued where the planner's
        model cannot hold the robot: a point inside a grown box or within the robot's
        radius of the floor edge (the grown boxes' circumscribed corners stick out of the
        true grown shape, about 1.2 cm for the shipped robot at the task's arc step, so the
        physical robot gets there without touching anything) reads the distance to a
        nearby point p the model holds plus p's geodesic distance, |q - p| + d(p): finite,
        and continuous where the point leaves the grown box.  p: the point projected onto
        the floor's usable part and out of the grown box it is in, repeated while that
        lands in another one; where that goes round in circles (a grown box at the floor
        edge, overlapping boxes) the nearest held points found directly (_nearest_free).
        The goal reward reads this (an infinite distance on two steps in a row made its
        progress inf - inf = NaN, which poisoned every Q value).  Infinite only where no
        held point reaches the goal and there are no way-points."""
        d = self(x, y)
        if np.isfinite(d):
            return d
        q = np.array([x, y], float)
        p = q.copy()
        for _ in range(8):  # overlapping grown boxes may take a few projections
            p = self._onto_floor(p)
            k = next((k for k, (nrm, off) in enumerate(self.halfplanes)
                      if np.all(nrm @ p - off < -_TOL)), None)
            if k is None:
                d = self(*p)  # read as any point the model holds
                if np.isfinite(d):
                    return float(np.hypot(*(p - q))) + d
                break
            p = _out_of_polygon(p, self.polys[k])
        # The projections went round in circles (a grown box at the floor edge, overlapping
        # or nearly touching boxes): the nearest held points, found directly.
        for p in self._nearest_free(q)[:16]:
            d = self(*p)
            if np.isfinite(d):
                return float(np.hypot(*(p - q))) + d
        if not len(self.verts):
            return np.inf
        # Last resort (no held point near q reaches the goal): straight to the nearest way-point.
        return float(np.min(np.hypot(*(self.verts - q).T) + self.d_verts))

    def _nearest_free(self, q) -> np.ndarray:
        """Points the model holds (on the floor's usable part, in no grown box) nearest to q,
        nearest first.  The nearest such point lies on that region's boundary: q's
        projection on a grown box's side or a floor line, a polygon vertex or floor corner,
        or a crossing of two of those segments."""
        xmin, ymin, xmax, ymax = self.bounds
        r = self.radius
        rect = np.array([[xmin + r, ymin + r], [xmax - r, ymin + r], [xmax - r, ymax - r],
                         [xmin + r, ymax - r]])
        polys = [np.asarray(p, float) for p in self.polys] + [rect]
        a = np.concatenate(polys)
        e = np.concatenate([np.roll(p, -1, axis=0) for p in polys]) - a
        proj = _nearest_on_segments(q, a, e)
        cand = np.concatenate([proj, a])
        free = self._holds(cand)
        reach = np.hypot(*(cand[free] - q).T).min(initial=np.inf)
        # Crossings: only of segments nearer to q than the nearest candidate so far.
        near = np.flatnonzero(np.hypot(*(proj - q).T) < reach)
        if len(near) > 1:
            i, j = np.triu_indices(len(near), 1)
            i, j = near[i], near[j]
            den = e[i, 0] * e[j, 1] - e[i, 1] * e[j, 0]
            w = a[j] - a[i]
            with np.errstate(divide="ignore", invalid="ignore"):
                s1 = (w[:, 0] * e[j, 1] - w[:, 1] * e[j, 0]) / den
                s2 = (w[:, 0] * e[i, 1] - w[:, 1] * e[i, 0]) / den
            ok = (np.abs(den) > 1e-15) & (s1 >= 0) & (s1 <= 1) & (s2 >= 0) & (s2 <= 1)
            x = a[i[ok]] + s1[ok, None] * e[i[ok]]
            cand = np.concatenate([cand[free], x[self._holds(x)]])
        else:
            cand = cand[free]
        return cand[np.argsort(np.hypot(*(cand - q).T), kind="stable")]

    def _holds(self, points) -> np.ndarray:
        """Mask of points on the floor's usable part and in no grown box."""
        points = np.atleast_2d(points)
        return point_in_rect(points, self.bounds, self.radius - _TOL) & \
            ~_inside_any(points, self.halfplanes, skip=None)

    def _onto_floor(self, p):
        """p moved into the part of the floor the robot's disc fits on (radius from the edge)."""
        xmin, ymin, xmax, ymax = self.bounds
        r = self.radius
        return np.array([min(max(p[0], xmin + r), xmax - r), min(max(p[1], ymin + r), ymax - r)])


def _nearest_on_segments(q, a, e):
    """The point of each segment a + t e (t in [0, 1]; rows of a and e) nearest to q."""
    t = np.clip(np.einsum("ij,ij->i", q - a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300),
                0.0, 1.0)
    return a + t[:, None] * e


def _out_of_polygon(p, poly, push: float = 1e-6):
    """The point of a convex polygon's boundary nearest to p (inside it), moved `push`
    metres further out (so it is no longer inside)."""
    a = np.asarray(poly, float)
    e = np.roll(a, -1, axis=0) - a
    c = _nearest_on_segments(p, a, e)
    dist = np.hypot(*(c - p).T)
    k = int(np.argmin(dist))
    away = c[k] - p
    n = np.hypot(*away)
    if n < 1e-12:  # on the boundary: out along the edge's outward normal (ccw polygon)
        away, n = np.array([e[k, 1], -e[k, 0]]), np.hypot(*e[k])
    return c[k] + away / n * push


def _disc_entries(points, goal, goal_radius):
    """Nearest point of the goal disc to each point, and the distance to it."""
    v = points - goal
    d = np.hypot(v[:, 0], v[:, 1])
    inside = d <= goal_radius
    scale = np.where(inside, 1.0, goal_radius / np.maximum(d, 1e-300))
    entry = np.where(inside[:, None], points, goal + v * scale[:, None])
    return entry, np.where(inside, 0.0, d - goal_radius)


class _TangentTest:
    """Which node pairs (i, j) leave both ends without entering their own (convex)
    polygons: the segment's direction d = b - a must not point into the polygon at a
    (cross(d, prev - a) and cross(d, next - a) of one sign, or zero), nor -d at b.

    With w = (u_y, -u_x) for u = prev - a (and next - a), cross(d, u) = d . w; a block of
    rows of the n x n test is a few broadcast products (no BLAS call, whose threads only
    compete on a busy machine), and only the pairs that pass it are gathered for the
    segment checks."""

    def __init__(self, nodes, prev, nxt, constrained):
        self.nodes = nodes
        u1, u2 = prev - nodes, nxt - nodes
        self.w1 = np.stack([u1[:, 1], -u1[:, 0]], axis=1)
        self.w2 = np.stack([u2[:, 1], -u2[:, 0]], axis=1)
        self.l2 = np.maximum(np.hypot(u2[:, 0], u2[:, 1]), 1e-12) ** 2
        self.free = ~np.asarray(constrained, bool)  # a source: every direction is tangent

    def pairs(self, i0, i1):
        """The pairs i < j, i in [i0, i1), that pass at both ends."""
        nd, w1, w2 = self.nodes, self.w1, self.w2
        c0 = i0 + 1  # only columns j > i can pair with these rows
        r = slice(i0, i1)
        dx = nd[c0:, 0][None, :] - nd[r, 0][:, None]
        dy = nd[c0:, 1][None, :] - nd[r, 1][:, None]
        tol = -1e-12 * (dx * dx + dy * dy)
        # At a_i toward b_j: cross(d, u_i) = d . w_i.
        ok = ((dx * w1[r, 0, None] + dy * w1[r, 1, None])
              * (dx * w2[r, 0, None] + dy * w2[r, 1, None]) >= tol * self.l2[r, None])
        ok |= self.free[r, None]
        # At b_j toward a_i: cross(-d, u_j) = -(d . w_j); the product keeps its sign.
        ok_j = ((dx * w1[None, c0:, 0] + dy * w1[None, c0:, 1])
                * (dx * w2[None, c0:, 0] + dy * w2[None, c0:, 1]) >= tol * self.l2[None, c0:])
        ok &= ok_j | self.free[None, c0:]
        ok &= np.arange(c0, len(nd))[None, :] > np.arange(i0, i1)[:, None]
        ii, jj = np.nonzero(ok)
        return ii + i0, jj + c0


def _inside_any(points, halfplanes, skip):
    """Mask of points strictly inside any polygon, given by its half-planes
    (polygon_halfplanes), other than their own (`skip`)."""
    inside = np.zeros(len(points), bool)
    for k, (nrm, off) in enumerate(halfplanes):
        s = points @ nrm.T - off  # (P, M): < 0 inside each half-plane
        hit = np.all(s < -_TOL, axis=1)
        if skip is not None:
            hit &= skip != k
        inside |= hit
    return inside


def _segments_free(a, b, halfplanes, aabbs):
    """Mask of segments a->b that enter no polygon's interior (Cyrus-Beck clipping)."""
    free = np.ones(len(a), bool)
    if not len(halfplanes):
        return free
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    d = b - a
    for (nrm, off), box in zip(halfplanes, aabbs):
        cand = np.flatnonzero(free & (hi[:, 0] >= box[0]) & (lo[:, 0] <= box[2])
                              & (hi[:, 1] >= box[1]) & (lo[:, 1] <= box[3]))
        if not len(cand):
            continue
        num = (off - _TOL)[None, :] - a[cand] @ nrm.T  # (S, M)
        den = d[cand] @ nrm.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / den
        parallel = np.abs(den) < 1e-15
        outside_parallel = np.any(parallel & (num <= 0), axis=1)
        t_lo = np.max(np.where(den < -1e-15, t, 0.0), axis=1, initial=0.0)
        t_hi = np.min(np.where(den > 1e-15, t, 1.0), axis=1, initial=1.0)
        blocked = (t_hi - t_lo > 1e-12) & ~outside_parallel
        free[cand[blocked]] = False
    return free
