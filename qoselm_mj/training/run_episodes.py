"""A run's per-episode trajectories (RUN/episodes/NNNNNN.npz): training and greedy
rollouts (pose, MuJoCo qpos/qvel per control step, actions, the agent's Q values at each
decision, rewards, outcome)."""

from __future__ import annotations

import io

import numpy as np

from .run_layout import SUBDIRS, RunError, RunLayout, one_line
from .run_records import Records

MAX_EPISODE_BYTES = 2**30
OUTCOMES = ("success", "collision", "timeout")


class RunEpisodes:
    def __init__(self, layout: RunLayout, records: Records):
        self.layout = layout
        self.records = records

    def save(self, episode: int, rollouts: dict) -> None:
        """rollouts: {'train': Rollout, 'greedy': Rollout or None}."""
        arrays = {}
        for kind, r in rollouts.items():
            if r is None:
                continue
            for k, v in r.arrays().items():
                arrays[f"{kind}_{k}"] = v
        self.layout.folder(self.layout.episodes_dir)
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        self.records.put(self.layout.episode_path(episode), buf.getvalue(), suffix=".npz")

    def load(self, episode: int) -> dict:
        """The arrays of a stored episode, checked (RunError naming the file if damaged)."""
        from ..statefile import StateFileError, read_arrays

        p = self.layout.episode_path(episode)
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{self.layout.path}: no trajectory for episode {episode}")
        self.layout.regular(p, "trajectory file", MAX_EPISODE_BYTES)
        try:
            z = read_arrays(p, max_bytes=4 * MAX_EPISODE_BYTES)
        except StateFileError as e:
            raise RunError(f"{one_line(e)} (a damaged trajectory; --resume rewrites it)") \
                from None
        problem = _episode_problem(z)
        if problem:
            raise RunError(f"{p}: damaged trajectory: {problem}")
        self.records.verify(p)
        return z

    def stored(self) -> list[int]:
        """The episodes with a stored file (names the project writes: NNNNNN.npz; a killed
        writer's leftover .part file is not one)."""
        self.layout.check_folders()
        d = self.layout.episodes_dir
        if not d.is_dir():
            return []
        return sorted(int(p.name[:-4]) for p in d.iterdir()
                      if SUBDIRS["episodes"].fullmatch(p.name))

    def damaged(self, upto: int) -> list[int]:
        """Stored episodes 1..upto whose file exists but cannot be read back whole."""
        bad = []
        for n in range(1, upto + 1):
            p = self.layout.episode_path(n)
            if p.exists() or p.is_symlink():
                try:
                    self.load(n)
                except RunError:
                    bad.append(n)
        return bad


def _episode_problem(z: dict) -> str | None:
    """Why the arrays of an episode file are not a stored episode (None if they are)."""
    kinds = sorted({k.split("_", 1)[0] for k in z})
    if not kinds or any(k not in ("train", "greedy") for k in kinds):
        return "unexpected arrays " + ", ".join(sorted(z))[:80]
    for kind in kinds:
        problem = _rollout_problem(z, kind)
        if problem:
            return problem
    return None


def _rollout_problem(z: dict, kind: str) -> str | None:
    """Why the `kind` rollout's arrays are not one (None if they are)."""
    a = {f: z.get(f"{kind}_{f}") for f in ("pose", "qpos", "qvel", "action", "reward",
                                           "outcome")}
    missing = [f for f, v in a.items() if v is None]
    if missing:
        return f"{kind} rollout lacks {', '.join(missing)}"
    if a["reward"].ndim != 1 or a["reward"].dtype.kind != "f":
        return f"{kind}_reward is not a float vector"
    if not np.all(np.isfinite(a["reward"])):
        return f"{kind}_reward holds values that are not finite"
    q = z.get(f"{kind}_q")
    if q is not None and q.dtype.kind == "f" and not np.all(np.isfinite(q)):
        return f"{kind}_q holds values that are not finite"
    T = len(a["reward"])
    for f, cols in (("pose", 3), ("qpos", None), ("qvel", None)):
        v = a[f]
        if v.ndim != 2 or v.shape[0] != T + 1 or (cols and v.shape[1] != cols) \
                or v.dtype.kind != "f":
            return f"{kind}_{f} has shape {v.shape} {v.dtype}, expected ({T + 1}, ...)"
        if not np.all(np.isfinite(v)):
            return f"{kind}_{f} holds values that are not finite"
    if a["action"].shape != (T,) or a["action"].dtype.kind not in "iu":
        return f"{kind}_action has shape {a['action'].shape}, expected ({T},)"
    if a["outcome"].ndim != 0 or a["outcome"].dtype.kind != "U" \
            or str(a["outcome"]) not in OUTCOMES:
        return f"{kind}_outcome is not one of {', '.join(OUTCOMES)}"
    return None
