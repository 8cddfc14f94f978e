"""Planar geometry of an arena: oriented boxes, their inflation by a disc, clearances.

Everything here is 2D (the floor plane) and vectorised over boxes.  A box is given by its
centre (x, y), half extents (hx, hy) and yaw (radians).  The planner uses the inflated
polygons; the task uses `clearance` for its reward and the scenario checks for start/goal.
"""

from __future__ import annotations

import math

import numpy as np

# Largest angle one polygon edge may turn through on an inflated corner.  A circumscribed
# polygon with step theta lengthens a path that wraps an arc by at most
# tan(theta/2)/(theta/2) - 1 = 0.33 % at theta = 0.2 rad, so the planner's lengths stay
# within 0.5 % of the exact rounded-corner lengths.
ARC_STEP = 0.2


def rotation(yaw):
    """2x2 rotation matrices for an array of yaw angles, shape (..., 2, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def box_corners(center, half, yaw):
    """Corners (N, 4, 2) of N oriented boxes, counter-clockwise."""
    center = np.atleast_2d(np.asarray(center, float))
    half = np.atleast_2d(np.asarray(half, float))
    yaw = np.atleast_1d(np.asarray(yaw, float))
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float)
    local = signs[None] * half[:, None, :]
    return center[:, None, :] + np.einsum("nij,nkj->nki", rotation(yaw), local)


def inflated_box_polygon(center, half, yaw, radius, arc_step=ARC_STEP):
    """Convex polygon (M, 2), counter-clockwise, that contains the box grown by `radius`.

    The Minkowski sum of a rectangle and a disc has straight sides and quarter-circle
    corners; each corner is replaced by the circumscribed polygon of its arc (vertices at
    radius / cos(theta / 2)), so the polygon is never smaller than the true shape and the
    robot's disc cannot touch the box along any path that avoids it.
    """
    cx, cy = center
    hx, hy = half
    if radius <= 0:
        return box_corners(center, half, yaw)[0]
    k = max(1, int(math.ceil((math.pi / 2) / arc_step)))
    theta = (math.pi / 2) / k
    r_out = radius / math.cos(theta / 2)
    corners = [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
    start_angles = [0.0, math.pi / 2, math.pi, 1.5 * math.pi]
    pts = []
    for (px, py), a0 in zip(corners, start_angles):
        for j in range(k):
            a = a0 + (j + 0.5) * theta
            pts.append((px + r_out * math.cos(a), py + r_out * math.sin(a)))
    pts = np.asarray(pts)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return pts @ rot.T + np.array([cx, cy])


def polygon_halfplanes(poly):
    """Outward normals (M, 2) and offsets (M,) of a convex CCW polygon: inside iff n.x < c."""
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum("ij,ij->i", normals, poly)
    return normals, offsets


class BoxSet:
    """N oriented boxes prepared for fast distance queries from a point."""

    def __init__(self, centers, halves, yaws):
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.halves = np.asarray(halves, float).reshape(-1, 2)
        self.yaws = np.asarray(yaws, float).reshape(-1)
        c, s = np.cos(self.yaws), np.sin(self.yaws)
        # Box-frame coordinates of a point p: (p @ axes - offsets).reshape(N, 2), where the
        # columns of `axes` are each box's x and y axes.
        ux = np.stack([c, s], axis=1)
        uy = np.stack([-s, c], axis=1)
        self._axes = np.empty((2, 2 * len(self.yaws)))
        self._axes[:, 0::2] = ux.T
        self._axes[:, 1::2] = uy.T
        self._offsets = np.empty(2 * len(self.yaws))
        self._offsets[0::2] = (self.centers * ux).sum(1)
        self._offsets[1::2] = (self.centers * uy).sum(1)
        self._half_flat = self.halves.reshape(-1).copy()

    def __len__(self):
        return len(self.centers)

    def signed_distance(self, point):
        """Signed distance (N,) from one point to each box surface (negative inside)."""
        q = (np.abs(np.asarray(point, float) @ self._axes - self._offsets) - self._half_flat)
        q = q.reshape(-1, 2)
        m = np.maximum(q, 0.0)
        return np.sqrt(np.einsum("ij,ij->i", m, m)) + np.minimum(q.max(axis=1), 0.0)

    def distance(self, point):
        """Distance from one point to the nearest box surface (negative inside a box)."""
        if not len(self):
            return math.inf
        return float(self.signed_distance(point).min())


class ClearanceTracker:
    """Distance to the nearest box, exact up to a horizon, at a few microseconds a query.

    The robot moves a few centimetres per control step, so the boxes that can be nearer
    than `horizon` change slowly.  A refresh computes all distances and keeps the boxes
    within horizon + slack; until the query point has moved slack from the refresh point,
    no other box can come within the horizon, so min(distance, horizon) stays exact.
    """

    def __init__(self, boxes: BoxSet, horizon: float, slack: float = 0.5):
        self.boxes = boxes
        self.horizon = float(horizon)
        self.slack = float(slack)
        self._anchor = (math.inf, math.inf)
        self._near = []

    def _refresh(self, px, py):
        self._anchor = (px, py)
        if not len(self.boxes):
            self._near = []
            return
        d = self.boxes.signed_distance((px, py))
        keep = np.flatnonzero(d < self.horizon + self.slack)
        b = self.boxes
        self._near = [
            (b.centers[i, 0], b.centers[i, 1], math.cos(b.yaws[i]), math.sin(b.yaws[i]),
             b.halves[i, 0], b.halves[i, 1])
            for i in keep
        ]

    def query(self, px: float, py: float) -> float:
        """min(distance from (px, py) to the nearest box surface, horizon)."""
        ax, ay = self._anchor
        if (px - ax) * (px - ax) + (py - ay) * (py - ay) > self.slack * self.slack * 0.999:
            self._refresh(px, py)
        best = self.horizon
        for cx, cy, c, s, hx, hy in self._near:
            dx = px - cx
            dy = py - cy
            qx = abs(dx * c + dy * s) - hx
            qy = abs(dy * c - dx * s) - hy
            if qx > 0.0:
                d = math.hypot(qx, qy) if qy > 0.0 else qx
            else:
                d = qy if qy > 0.0 else max(qx, qy)
            if d < best:
                best = d
        return best


def point_in_rect(points, bounds, inset=0.0):
    """Mask of points inside the axis-aligned rectangle (xmin, ymin, xmax, ymax) shrunk by inset."""
    p = np.atleast_2d(points)
    xmin, ymin, xmax, ymax = bounds
    return (
        (p[:, 0] >= xmin + inset)
        & (p[:, 0] <= xmax - inset)
        & (p[:, 1] >= ymin + inset)
        & (p[:, 1] <= ymax - inset)
    )
