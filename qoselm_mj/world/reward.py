"""The paper's reinforcement return (sec. 4.1): R = R_obs + R_goal per control step.

    R_obs  = -1.0  collision with an obstacle
             -0.4  moving toward the obstacles
             +0.6  moving away from the obstacles
              0    any other movement
    R_goal = +0.5  getting closer to the target
             -0.5  getting farther from the target
              0    any other movement

The paper says both terms come from "the relative movement direction" of the robot and
the obstacles / the target.  They are read here from distances, per control step:

* obstacles: the clearance d (distance from the robot's footprint to the nearest obstacle
  or wall surface) clipped to an influence radius, c = min(d, influence);
* goal: the distance g from the robot's centre to the goal centre.

A step of length s that changes the distance by D moves *toward* if D < -t, *away* if
D > t, and is "another movement state" otherwise, with the threshold
t = max(dead_band, s cos(cone)).  Since D = -s cos(phi) for a step at angle phi from the
direction to the target (or to the nearest obstacle point), this says: toward means the
movement direction lies within `cone` degrees of the target's direction, away within
`cone` of the opposite direction, anything else (sideways, standing still, or farther
than `influence` from every obstacle) is "another movement state"; so is a step exactly
at the cone angle (within TIE_TOLERANCE, so the class never hangs on rounding).  cone =
90 reduces to the sign of the distance change (with the small absolute dead band only).
"""

from __future__ import annotations

import math

from .options import ENV_DEFAULTS

R_COLLISION = -1.0
R_TOWARD_OBSTACLE = -0.4
R_AWAY_FROM_OBSTACLE = 0.6
R_CLOSER_TO_GOAL = 0.5
R_FARTHER_FROM_GOAL = -0.5

# The defaults are the [env] settings' (qoselm_mj.world.options, their one source).
DEFAULT_INFLUENCE = ENV_DEFAULTS["influence"]  # metres of clearance that shape the reward
DEFAULT_DEAD_BAND = ENV_DEFAULTS["dead_band"]  # metres per control step ("another state")
DEFAULT_GOAL_CONE = ENV_DEFAULTS["goal_cone"]  # degrees
DEFAULT_OBSTACLE_CONE = ENV_DEFAULTS["obstacle_cone"]  # degrees
DEFAULT_PROGRESS_STEP = ENV_DEFAULTS["progress_step"]  # metres earning +0.5 ("progress")
# Distance changes within this much of the threshold are "another movement state", not
# toward / away.  A step exactly at the cone angle is a tie decided by the last bits of
# the physics otherwise: on paper_fig7 the robot starts heading at 45 degrees to the
# axis-aligned boxes, and driving straight its clearance changes by s cos(45 deg) to
# within 1e-16 m for many steps, so a MuJoCo build (or libm) one ulp apart gave other
# rewards there and, 30 episodes later, another TD run.  Far below any physical scale.
TIE_TOLERANCE = 1e-9  # metres


def movement_threshold(step_length: float, cone_deg: float, dead_band: float) -> float:
    """Distance change a step must exceed to count as toward/away: max(dead band, s cos(cone))."""
    return max(dead_band, step_length * math.cos(math.radians(cone_deg)))


def movement(change: float, step_length: float, cone: float, dead_band: float) -> int:
    """-1 toward, +1 away, 0 another movement state, for a distance change over one step
    (a change within TIE_TOLERANCE of the threshold is another movement state)."""
    t = movement_threshold(step_length, cone, dead_band) + TIE_TOLERANCE
    return -1 if change < -t else (1 if change > t else 0)


def obstacle_reward(clearance_before: float, clearance_after: float, collided: bool,
                    step_length: float = 0.0, influence: float = DEFAULT_INFLUENCE,
                    dead_band: float = DEFAULT_DEAD_BAND,
                    cone: float = DEFAULT_OBSTACLE_CONE) -> float:
    """R_obs of the paper's sec. 4.1 table (left)."""
    if collided:
        return R_COLLISION
    change = min(clearance_after, influence) - min(clearance_before, influence)
    m = movement(change, step_length, cone, dead_band)
    return {-1: R_TOWARD_OBSTACLE, 0: 0.0, 1: R_AWAY_FROM_OBSTACLE}[m]


def goal_reward(distance_before: float, distance_after: float, step_length: float = 0.0,
                dead_band: float = DEFAULT_DEAD_BAND, cone: float = DEFAULT_GOAL_CONE) -> float:
    """R_goal of the paper's sec. 4.1 table (right)."""
    m = movement(distance_after - distance_before, step_length, cone, dead_band)
    return {-1: R_CLOSER_TO_GOAL, 0: 0.0, 1: R_FARTHER_FROM_GOAL}[m]


def progress_goal_reward(distance_before: float, distance_after: float,
                         step_ref: float = DEFAULT_PROGRESS_STEP) -> float:
    """R_goal read as the actual change of distance (option goal_reward = "progress").

    The paper's values, in proportion: +0.5 for closing the distance by `step_ref` (a full
    forward step straight at the target), -0.5 for opening it by as much, linear between,
    clipped to [-0.5, +0.5].  Summed over an episode it is (start distance - end distance)
    x 0.5 / step_ref, the same for every path that arrives, so with discounting it pays
    progress made early: a detour loses, where the cone reading pays every in-cone step the
    same +0.5 and so pays long approaches more.
    """
    frac = (distance_before - distance_after) / step_ref
    return R_CLOSER_TO_GOAL * min(max(frac, -1.0), 1.0)


def paper_reward(before, after, step_length: float = 0.0, options=None) -> float:
    """R = R_obs + R_goal (sec. 4.1: "the final return was the sum of the two parts") of one
    control step of length `step_length` (m) from `before` to `after`, the task's measures
    of its two ends (world.task.Measure: this reads their clearance, reward_distance and
    the end's collided), under the environment's `options` (world.options.EnvOptions, the
    defaults if None): influence, dead_band, goal_cone, obstacle_cone, goal_reward,
    progress_step.

    goal_reward "cone" is the paper's table as read above (default); "progress" reads R_goal
    as the actual change of distance (progress_goal_reward); "geodesic" is "progress" with
    the distances measured along the shortest path around the obstacles (the task measures
    them), so a step that must move away from the goal to get round a wall or out of a
    trap is not punished."""
    if options is None:
        from .options import EnvOptions

        options = EnvOptions()
    r_obs = obstacle_reward(before.clearance, after.clearance, after.collided, step_length,
                            influence=options.influence, dead_band=options.dead_band,
                            cone=options.obstacle_cone)
    if options.goal_reward in ("progress", "geodesic"):
        return r_obs + progress_goal_reward(before.reward_distance, after.reward_distance,
                                            step_ref=options.progress_step)
    return r_obs + goal_reward(before.reward_distance, after.reward_distance, step_length,
                               dead_band=options.dead_band, cone=options.goal_cone)
