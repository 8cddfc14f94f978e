"""The Gymnasium face of the task under its public name: ``qoselm_mj.gym`` (the
implementation is `qoselm_mj.world.gym`).  ``gymnasium.make("qoselm_mj.gym:QoselmMJ-v0")``
imports this module, which registers the id."""

from .world.gym import *  # noqa: F401,F403
from .world.gym import __all__  # noqa: F401
