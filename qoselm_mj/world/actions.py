"""The discrete action sets and their wheel-speed commands: the one place they are defined.

Each action is a body velocity (forward speed v in m/s, yaw rate omega in rad/s), turned
into the two wheel speeds by the robot's differential-drive kinematics.

* ``arc3`` (default): forward, arc left, arc right.  Every action makes progress, so the
  robot never stalls, and an arc's radius (0.2 m) is tight enough to round any obstacle.
* ``arc5``: arc3 plus spin left / spin right on the spot, for arenas with dead ends.
"""

from __future__ import annotations

import numpy as np

from .robot import robot_info

# name: (v, omega)
ACTION_SETS = {
    "arc3": (("forward", 0.5, 0.0), ("left", 0.3, 1.5), ("right", 0.3, -1.5)),
    "arc5": (("forward", 0.5, 0.0), ("left", 0.3, 1.5), ("right", 0.3, -1.5),
             ("spin_left", 0.0, 2.0), ("spin_right", 0.0, -2.0)),
}


class ActionSet:
    """Index -> wheel speeds (rad/s, left and right)."""

    def __init__(self, name: str = "arc3"):
        if name not in ACTION_SETS:
            raise ValueError(f"unknown action set {name!r}; choose one of {', '.join(ACTION_SETS)}")
        self.name = name
        robot = robot_info()
        self.names = tuple(a[0] for a in ACTION_SETS[name])
        self.body = np.array([(v, w) for _, v, w in ACTION_SETS[name]])
        self.wheels = np.array([robot.wheel_speeds(v, w) for _, v, w in ACTION_SETS[name]])
        if np.any(np.abs(self.wheels) > robot.max_wheel_speed + 1e-9):
            raise ValueError(f"action set {name} exceeds the wheel speed limit")

    def __len__(self):
        return len(self.names)

    def command(self, index: int) -> np.ndarray:
        """The wheel-speed action for the environment."""
        return self.wheels[index]
