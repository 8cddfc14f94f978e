"""Shared test helpers."""

from qoselm_mj.config import resolve
from qoselm_mj.train import train


def make_run(path, episodes=3, seed=0, time_limit=8.0):
    """A short TD run on paper_fig7 (a few seconds), for the render and report tests."""
    cfg = resolve("td", None, [f"env.time_limit={time_limit}"], scenario="paper_fig7",
                  episodes=episodes, seed=seed)
    return train(cfg, path, quiet=True)
