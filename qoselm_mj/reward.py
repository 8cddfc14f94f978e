"""The paper's reinforcement return (sec. 4.1): R = R_obs + R_goal per control step.

    R_obs  = -1.0  collision with an obstacle
             -0.4  moving toward the obstacles
             +0.6  moving away from the obstacles
              0    any other movement
    R_goal = +0.5  getting closer to the target
             -0.5  getting farther from the target
              0    any other movement

"Toward / away from the obstacles" is read from the clearance d (distance from the robot's
footprint to the nearest obstacle or wall surface) clipped to an influence radius: with
c = min(d, influence), a step that lowers c by more than the dead band moves toward the
obstacles, one that raises it by more than the dead band moves away, anything else
(including every step taken farther than `influence` from all obstacles) is "other".
The goal term compares the distance to the goal centre before and after the step, with
the same dead band.  The dead band is in metres per control step.
"""

from __future__ import annotations

R_COLLISION = -1.0
R_TOWARD_OBSTACLE = -0.4
R_AWAY_FROM_OBSTACLE = 0.6
R_CLOSER_TO_GOAL = 0.5
R_FARTHER_FROM_GOAL = -0.5

DEFAULT_INFLUENCE = 1.0  # metres of clearance within which obstacles shape the reward
DEFAULT_DEAD_BAND = 0.002  # metres per control step


def obstacle_reward(clearance_before: float, clearance_after: float, collided: bool,
                    influence: float = DEFAULT_INFLUENCE,
                    dead_band: float = DEFAULT_DEAD_BAND) -> float:
    """R_obs of the paper's sec. 4.1 table (left)."""
    if collided:
        return R_COLLISION
    change = min(clearance_after, influence) - min(clearance_before, influence)
    if change < -dead_band:
        return R_TOWARD_OBSTACLE
    if change > dead_band:
        return R_AWAY_FROM_OBSTACLE
    return 0.0


def goal_reward(distance_before: float, distance_after: float,
                dead_band: float = DEFAULT_DEAD_BAND) -> float:
    """R_goal of the paper's sec. 4.1 table (right)."""
    change = distance_after - distance_before
    if change < -dead_band:
        return R_CLOSER_TO_GOAL
    if change > dead_band:
        return R_FARTHER_FROM_GOAL
    return 0.0


def paper_reward(clearance_before, clearance_after, collided, distance_before,
                 distance_after, influence=DEFAULT_INFLUENCE, dead_band=DEFAULT_DEAD_BAND):
    """R = R_obs + R_goal (sec. 4.1: "the final return was the sum of the two parts")."""
    return (obstacle_reward(clearance_before, clearance_after, collided, influence, dead_band)
            + goal_reward(distance_before, distance_after, dead_band))
