"""Gymnasium registration of ``QoselmMJ-v0``, importing nothing heavy (no MuJoCo, no
gymnasium module of ours): Gymnasium 0.26-0.29 calls `register` on its own import
through the ``gymnasium.envs`` entry point in pyproject.toml; ``qoselm_mj.gym`` calls it
on import for every version.

Gymnasium 1.0 removed that plugin mechanism (its v1.0.0 release notes, "Removing the
plugin system"), so there ``gymnasium.make("QoselmMJ-v0")`` needs the module imported
first; ``gymnasium.make("qoselm_mj.gym:QoselmMJ-v0")`` does that import itself.
"""

from __future__ import annotations

ENV_ID = "QoselmMJ-v0"
ENTRY_POINT = "qoselm_mj.gym:QoselmEnv"


def default_max_episode_steps() -> int:
    """Control steps in an episode at the default time limit (60 s / 0.25 s = 240)."""
    from .options import ENV_DEFAULTS

    return int(round(ENV_DEFAULTS["time_limit"] / ENV_DEFAULTS["control_timestep"]))


def register() -> None:
    """Register ENV_ID with Gymnasium (idempotent)."""
    from gymnasium.envs.registration import register as gym_register
    from gymnasium.envs.registration import registry

    if ENV_ID not in registry:
        gym_register(id=ENV_ID, entry_point=ENTRY_POINT, kwargs={"scenario": "paper_fig7"},
                     max_episode_steps=default_max_episode_steps())
