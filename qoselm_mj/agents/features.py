"""What the learners see of an observation: a feature vector and a discrete state.

Both read only the sensed observation (rangefinder fan and goal distance / bearing), as
the paper's robot does ("the external environment information that the mobile robot can
perceive", sec. 2.5).
"""

from __future__ import annotations

import math

import numpy as np

GOAL_SCALE = 10.0  # metres: goal distances are divided by this (clipped at 1)


def feature_vector(obs) -> np.ndarray:
    """Raw ELM input in [-1, 1]: every beam (2r - 1), sin and cos of the goal bearing, distance."""
    r = obs["ranges"]
    dist, s, c = obs["goal"]
    out = np.empty(len(r) + 3)
    np.multiply(r, 2.0, out=out[:len(r)])
    out[:len(r)] -= 1.0
    out[len(r)] = s
    out[len(r) + 1] = c
    out[len(r) + 2] = 2.0 * min(dist / GOAL_SCALE, 1.0) - 1.0
    return out


class FeatureMap:
    """Observation -> ELM input vector.

    kind = "raw": every beam, linearly (the literal sensed state; n_beams + 3 inputs).
    kind = "sectors" (default): the fan ahead of the robot (`span` degrees) cut into
    `n_sectors` sectors; each gives the proximity of its nearest reading,
    1 - min(range, near) / near, mapped to [-1, 1], so the inputs are sensitive where
    obstacles matter (within `near` metres) and few enough (n_sectors + 3) for a random
    hidden layer of modest size to resolve them.  Both end with sin and cos of the goal
    bearing and the scaled goal distance.
    """

    def __init__(self, kind: str, beam_angles, cutoff: float, n_sectors: int = 5,
                 span: float = 180.0, near: float = 1.5):
        if kind not in ("raw", "sectors"):
            raise ValueError(f"unknown feature kind {kind!r}")
        self.kind = kind
        deg = np.degrees(np.asarray(beam_angles, float))
        self.n_beams = len(deg)
        self.scale = float(cutoff) / float(near)
        if kind == "sectors":
            edges = np.linspace(-span / 2, span / 2, n_sectors + 1)
            groups = []
            for lo, hi in zip(edges[:-1], edges[1:]):
                g = np.flatnonzero((deg >= lo - 1e-9) & (deg <= hi + 1e-9))
                if not len(g):  # a sector between two beams: use the nearest beam
                    g = np.array([int(np.argmin(np.abs(deg - (lo + hi) / 2)))])
                groups.append(g)
            self.groups = groups
            # One reduceat over the beams gathered sector by sector gives all the minima.
            self._order = np.concatenate(groups)
            self._starts = np.cumsum([0] + [len(g) for g in groups[:-1]])
            self.n_features = n_sectors + 3
        else:
            self.groups = None
            self.n_features = self.n_beams + 3

    def __call__(self, obs) -> np.ndarray:
        if self.groups is None:
            return feature_vector(obs)
        r = obs["ranges"]
        dist, s, c = obs["goal"].tolist()
        n = len(self.groups)
        out = np.empty(n + 3)
        m = np.minimum.reduceat(r[self._order], self._starts)  # nearest reading per sector
        np.minimum(m * self.scale, 1.0, out=out[:n])  # range / near, clipped at 1
        out[:n] *= -2.0
        out[:n] += 1.0  # proximity 1 - range/near, in [-1, 1]
        out[n] = s
        out[n + 1] = c
        out[n + 2] = 2.0 * min(dist / GOAL_SCALE, 1.0) - 1.0
        return out


class Discretizer:
    """Tabular state for the TD baseline.

    State = (goal bearing sector, nearest obstacle bin ahead, on the left, on the right).
    The bearing circle is cut into `bearing_bins` equal sectors centred on straight ahead;
    "ahead" is the beams within 30 degrees of the heading, "left" 30 to 100 degrees, "right"
    -100 to -30 degrees; each reads near (< range_near), mid (< range_mid) or far.
    """

    def __init__(self, beam_angles, cutoff: float, bearing_bins: int = 8,
                 range_near: float = 0.45, range_mid: float = 1.0):
        deg = np.degrees(np.asarray(beam_angles))
        self.groups = [np.flatnonzero(np.abs(deg) <= 30.0),
                       np.flatnonzero((deg > 30.0) & (deg <= 100.0)),
                       np.flatnonzero((deg < -30.0) & (deg >= -100.0))]
        self.groups = [g if len(g) else np.arange(len(deg)) for g in self.groups]
        self.cutoff = float(cutoff)
        self.bearing_bins = int(bearing_bins)
        self.thresholds = (range_near / cutoff, range_mid / cutoff)
        self.n_states = self.bearing_bins * 27

    def __call__(self, obs) -> int:
        r = obs["ranges"]
        _, s, c = obs["goal"]
        b = math.atan2(s, c)
        width = 2 * math.pi / self.bearing_bins
        sector = int(((b + width / 2) % (2 * math.pi)) // width) % self.bearing_bins
        code = 0
        near, mid = self.thresholds
        for g in self.groups:
            m = float(r[g].min())
            code = code * 3 + (0 if m < near else 1 if m < mid else 2)
        return sector * 27 + code
