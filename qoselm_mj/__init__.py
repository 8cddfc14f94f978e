"""qoselm-mj: Q-OSELM and PSO-ELM obstacle avoidance for a MuJoCo wheeled robot.

    import qoselm_mj
    env = qoselm_mj.load("paper_fig7")      # a dm_control rl.control.Environment
"""

import os as _os

# Off-screen rendering by default: EGL works headless (also on the CPU through Mesa).
# This must happen before mujoco or dm_control is imported; a user's choice is kept.
_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] == "egl":
    _os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

__version__ = "0.1.0"


def load(scenario="paper_fig7", **kwargs):
    """The navigation task as a dm_control Environment; see `qoselm_mj.task.load`."""
    from .task import load as _load

    return _load(scenario, **kwargs)


__all__ = ["load", "__version__"]
