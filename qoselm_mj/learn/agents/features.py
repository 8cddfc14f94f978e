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


def feature_map(cfg: dict, beam_angles, cutoff: float) -> FeatureMap:
    """The FeatureMap of an [agent] configuration."""
    return FeatureMap(cfg["features"], beam_angles, cutoff, cfg["n_sectors"],
                      cfg["sector_span"], cfg["near"])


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
        # The three minima in one gather and one reduceat (the same values as r[g].min()).
        self._order = np.concatenate(self.groups)
        self._starts = np.cumsum([0] + [len(g) for g in self.groups[:-1]])

    def __call__(self, obs) -> int:
        r = obs["ranges"]
        _, s, c = obs["goal"]
        b = math.atan2(s, c)
        width = 2 * math.pi / self.bearing_bins
        sector = int(((b + width / 2) % (2 * math.pi)) // width) % self.bearing_bins
        code = 0
        near, mid = self.thresholds
        for m in np.minimum.reduceat(r[self._order], self._starts).tolist():
            code = code * 3 + (0 if m < near else 1 if m < mid else 2)
        return sector * 27 + code


def discretizer(cfg: dict, beam_angles, cutoff: float) -> Discretizer:
    """The TD table's Discretizer of an [agent] configuration."""
    return Discretizer(beam_angles, cutoff, cfg["bearing_bins"], cfg["range_near"],
                       cfg["range_mid"])


# ------------------------------------------------------------------------------ other envs
#
# What the learners see of another environment's observation (a Gymnasium Box): see
# qoselm_mj.learn.learners.

BOUND_LIMIT = 1e6  # a Box bound at or beyond this magnitude counts as unbounded
STANDARD_SPAN = 5.0  # unbounded inputs: standard deviations that map to +-1


class BoxScaler:
    """A Box observation -> a flat input vector in [-1, 1].

    Each dimension with finite bounds (of magnitude < BOUND_LIMIT; Gymnasium's CartPole
    writes float32's maximum for "unbounded") is mapped linearly from [low, high] to
    [-1, 1]; every other one is standardised with running statistics (mean and variance
    of the observations passed to `observe`, i.e. those of training steps) and divided by
    STANDARD_SPAN, so +-5 standard deviations span [-1, 1].  All are clipped to [-1, 1].
    `observe` only collects; `refresh` (after each training episode) adds what was
    collected to the statistics (Chan et al.'s pairwise update) and takes the new scaling,
    so one episode's inputs are scaled alike and calling the scaler never moves anything
    (predict and greedy episodes see frozen statistics).  The statistics and anything
    collected are part of get_state().
    """

    def __init__(self, low, high):
        low = np.asarray(low, np.float64).reshape(-1)
        high = np.asarray(high, np.float64).reshape(-1)
        self.bounded = (np.isfinite(low) & np.isfinite(high) & (np.abs(low) < BOUND_LIMIT)
                        & (np.abs(high) < BOUND_LIMIT) & (high > low))
        self.n_features = len(low)
        # x' = x * scale + shift; for the unbounded dims scale and shift follow the statistics
        self.scale = np.where(self.bounded, 2.0 / np.where(self.bounded, high - low, 1.0), 1.0)
        self.shift = np.where(self.bounded, -1.0 - low * self.scale, 0.0)
        self._free = np.flatnonzero(~self.bounded)
        self.count = 0
        self.mean = np.zeros(len(self._free))
        self.m2 = np.zeros(len(self._free))
        self._pending = []
        self._take_scaling()

    def _take_scaling(self):
        if len(self._free):
            var = self.m2 / self.count if self.count > 1 else np.ones(len(self._free))
            s = 1.0 / (STANDARD_SPAN * np.maximum(np.sqrt(var), 1e-8))
            self.scale[self._free] = s
            self.shift[self._free] = -self.mean * s

    def observe(self, x) -> None:
        """Collect one training observation for the running statistics."""
        if len(self._free):
            self._pending.append(np.array(x, np.float64).reshape(-1)[self._free])

    def refresh(self, stored=()) -> None:
        """Add the collected observations to the statistics and rescale.  stored: arrays
        of inputs this scaler produced before (a learner's stored transitions, (n, d)),
        mapped in place to the new scaling, so old and new samples are scaled alike
        (values clipped before stay at the edge they were clipped to)."""
        if not self._pending:
            return
        old_scale, old_shift = self.scale.copy(), self.shift.copy()
        batch = np.array(self._pending)
        self._pending = []
        n, mean = len(batch), batch.mean(0)
        m2 = ((batch - mean) ** 2).sum(0)
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * (n / total)
        self.m2 = self.m2 + m2 + delta ** 2 * (self.count * n / total)
        self.count = total
        self._take_scaling()
        f = self._free
        if len(f):
            a = self.scale[f] / old_scale[f]
            c = self.shift[f] - old_shift[f] * a
            for X in stored:
                Y = X[:, f] * a + c
                np.clip(Y, -1.0, 1.0, out=Y)
                X[:, f] = Y

    def __call__(self, x) -> np.ndarray:
        out = np.multiply(np.asarray(x, np.float64).reshape(-1), self.scale)
        out += self.shift
        np.minimum(out, 1.0, out=out)
        np.maximum(out, -1.0, out=out)
        return out

    def get_state(self) -> dict:
        return {"count": int(self.count), "mean": self.mean.copy(), "m2": self.m2.copy(),
                "pending": np.array(self._pending, np.float64).reshape(len(self._pending),
                                                                 len(self._free))}

    def set_state(self, state: dict) -> None:
        """Restore get_state() output (ValueError if it does not fit)."""
        from .base import check_rows, check_state

        template = self.get_state()
        template["pending"] = None
        check_state(template, state, "scaler")
        check_rows(state["pending"], (len(self._free),), "scaler.pending")
        arrays = (state["mean"], state["m2"], state["pending"])
        if int(state["count"]) < 0 or not all(np.all(np.isfinite(a)) for a in arrays) \
                or np.any(state["m2"] < 0):
            raise ValueError("scaler: statistics out of range")
        self.count = int(state["count"])
        self.mean = state["mean"].astype(np.float64, copy=True)
        self.m2 = state["m2"].astype(np.float64, copy=True)
        self._pending = list(state["pending"].astype(np.float64))
        self._take_scaling()


class BoxDiscretizer:
    """A Box observation -> one tabular state: the BoxScaler's inputs, each cut into `bins`
    equal bins over [-1, 1], combined (bins ** n_features states)."""

    MAX_STATES = 10_000_000

    def __init__(self, scaler: BoxScaler, bins: int):
        self.scaler = scaler
        self.bins = int(bins)
        n = scaler.n_features
        if self.bins ** n > self.MAX_STATES:
            raise ValueError(f"{self.bins} bins in each of {n} dimensions make "
                             f"{self.bins ** n} states, more than {self.MAX_STATES}; "
                             f"use fewer bins (agent.bearing_bins)")
        self.n_states = self.bins ** n
        self._radix = self.bins ** np.arange(n - 1, -1, -1)

    def __call__(self, x) -> int:
        u = self.scaler(x)
        k = np.minimum(((u + 1.0) * (self.bins / 2.0)).astype(np.int64), self.bins - 1)
        return int(k @ self._radix)


class FlatRobotInputs:
    """The robot's feature map or discretiser on the flat observation of its Gymnasium
    face (qoselm_mj.gym: the n_beams ranges, then goal distance, sin, cos)."""

    def __init__(self, inner, n_beams: int):
        self.inner = inner
        self.n_beams = int(n_beams)
        for k in ("n_features", "n_states"):
            if hasattr(inner, k):
                setattr(self, k, getattr(inner, k))

    def __call__(self, x):
        o = np.asarray(x, np.float64)
        return self.inner({"ranges": o[:self.n_beams], "goal": o[self.n_beams:]})
