"""qoselm-mj: Q-OSELM and PSO-ELM obstacle avoidance for a MuJoCo wheeled robot.

    import qoselm_mj
    env = qoselm_mj.load("paper_fig7")      # a dm_control rl.control.Environment

    from qoselm_mj import QOSELM, PSOELM, TabularTD   # SB3-shaped (qoselm_mj.learn.learners)
    model = QOSELM(gymnasium.make("CartPole-v1"), seed=0).learn(total_timesteps=50_000)
"""

import os as _os

# Off-screen rendering by default: EGL works headless (also on the CPU through Mesa).
# This must happen before mujoco or dm_control is imported; a user's choice is kept.
_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] == "egl":
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__version__ = "0.1.0"


def load(scenario="paper_fig7", **kwargs):
    """The navigation task as a dm_control Environment; see `qoselm_mj.world.task.load`."""
    from .world.task import load as _load

    return _load(scenario, **kwargs)


_LEARNERS = ("QOSELM", "PSOELM", "PSOELMBatch", "TabularTD", "QOSELMLOO", "QOSELMEnsemble")


def __getattr__(name):
    # The learners are imported on first use, so `import qoselm_mj` stays light (and
    # neither this nor the learners import torch or Stable-Baselines3).
    if name in _LEARNERS:
        from .learn import learners

        return getattr(learners, name)
    raise AttributeError(f"module 'qoselm_mj' has no attribute {name!r}")


__all__ = ["load", "__version__", *_LEARNERS]
