"""Every case of the paper's two reward tables (sec. 4.1)."""

import math

import numpy as np
import pytest

from qoselm_mj.world import reward as rw
from qoselm_mj.world.options import EnvOptions
from qoselm_mj.world.task import Measure

INF = rw.DEFAULT_INFLUENCE
EPS = rw.DEFAULT_DEAD_BAND


def _reward(clear_before, clear_after, collided, dist_before, dist_after, step=0.0,
            options=None):
    """paper_reward of one step between two measures with these clearances / distances."""
    before = Measure((0.0, 0.0, 0.0), clear_before, dist_before, False, dist_before)
    after = Measure((0.0, 0.0, 0.0), clear_after, dist_after, collided, dist_after)
    return rw.paper_reward(before, after, step, options)


@pytest.mark.parametrize("before,after,collided,expected", [
    (0.50, 0.40, True, -1.0),  # collision with obstacles
    (0.50, 0.60, True, -1.0),  # collision wins over moving away
    (0.50, 0.45, False, -0.4),  # movement toward the obstacles
    (INF + 0.5, INF - 0.1, False, -0.4),  # entering the influence radius is "toward"
    (0.45, 0.50, False, 0.6),  # far from (away from) the obstacles
    (INF - 0.1, INF + 0.5, False, 0.6),  # leaving the influence radius is "away"
    (0.50, 0.50, False, 0.0),  # another movement state: no change
    (0.50, 0.50 - EPS / 2, False, 0.0),  # inside the dead band
    (0.50, 0.50 + EPS / 2, False, 0.0),
    (INF + 0.2, INF + 0.1, False, 0.0),  # outside the influence radius: no obstacle term
    (INF + 0.1, INF + 0.9, False, 0.0),
])
def test_obstacle_table(before, after, collided, expected):
    assert rw.obstacle_reward(before, after, collided) == expected


@pytest.mark.parametrize("before,after,expected", [
    (5.0, 4.9, 0.5),  # close to the target point
    (5.0, 5.1, -0.5),  # stay away from the target point
    (5.0, 5.0, 0.0),  # another movement state
    (5.0, 5.0 - EPS / 2, 0.0),
    (5.0, 5.0 + EPS / 2, 0.0),
])
def test_goal_table(before, after, expected):
    assert rw.goal_reward(before, after) == expected


def test_total_is_the_sum_of_both_parts():
    assert _reward(0.5, 0.4, False, 5.0, 4.9) == pytest.approx(-0.4 + 0.5)
    assert _reward(0.4, 0.5, False, 5.0, 5.1) == pytest.approx(0.6 - 0.5)
    assert _reward(0.4, 0.3, True, 5.0, 4.9) == pytest.approx(-1.0 + 0.5)
    assert _reward(3.0, 3.0, False, 5.0, 5.0) == 0.0


def test_each_cone_option_shapes_its_own_term():
    # A 0.1 m step at 60 degrees from the target's direction changes the distance by
    # -0.05 m: inside an 80 degree cone (threshold 0.1 cos 80 = 0.017), outside 45 (0.071).
    far = 5.0  # no obstacle within the influence radius: R_obs = 0
    wide_goal, wide_obstacle = EnvOptions(goal_cone=80.0), EnvOptions(obstacle_cone=80.0)
    assert _reward(far, far, False, 5.0, 4.95, 0.1, wide_goal) == pytest.approx(0.5)
    assert _reward(far, far, False, 5.0, 4.95, 0.1, wide_obstacle) == 0.0
    assert _reward(0.5, 0.45, False, 5.0, 5.0, 0.1, wide_obstacle) == pytest.approx(-0.4)
    assert _reward(0.5, 0.45, False, 5.0, 5.0, 0.1, wide_goal) == 0.0


def test_dead_band_and_influence_are_parameters():
    assert rw.obstacle_reward(0.5, 0.49, False, dead_band=0.02) == 0.0
    assert rw.obstacle_reward(0.5, 0.49, False, dead_band=0.001) == -0.4
    assert rw.obstacle_reward(2.0, 1.9, False, influence=1.0) == 0.0
    assert rw.obstacle_reward(2.0, 1.9, False, influence=3.0) == -0.4


@pytest.mark.parametrize("angle_deg,expected", [
    (0.0, 0.5), (30.0, 0.5), (44.0, 0.5),  # moving toward the target: within the cone
    (46.0, 0.0), (90.0, 0.0), (134.0, 0.0),  # sideways: another movement state
    (136.0, -0.5), (180.0, -0.5),  # moving away from the target
])
def test_goal_cone_reads_the_movement_direction(angle_deg, expected):
    # A step of 0.1 m at angle phi from the direction to a far target changes the distance
    # by about -0.1 cos(phi).
    step = 0.1
    change = -step * math.cos(math.radians(angle_deg))
    assert rw.goal_reward(5.0, 5.0 + change, step_length=step, cone=45.0) == expected


@pytest.mark.parametrize("angle_deg,expected", [
    (10.0, -0.4), (80.0, 0.0), (170.0, 0.6),
])
def test_obstacle_cone_reads_the_movement_direction(angle_deg, expected):
    step = 0.1
    change = -step * math.cos(math.radians(angle_deg))
    assert rw.obstacle_reward(0.5, 0.5 + change, False, step_length=step, cone=45.0) == expected


def test_cone_90_is_the_sign_of_the_change():
    assert rw.goal_reward(5.0, 4.99, step_length=0.1, cone=90.0) == 0.5
    assert rw.goal_reward(5.0, 5.01, step_length=0.1, cone=90.0) == -0.5
    assert rw.obstacle_reward(0.5, 0.49, False, step_length=0.1, cone=90.0) == -0.4


def test_progress_reading_of_r_goal_keeps_the_papers_values():
    from qoselm_mj.world.reward import progress_goal_reward

    assert progress_goal_reward(5.0, 4.875) == pytest.approx(0.5)  # a full step straight at it
    assert progress_goal_reward(5.0, 5.125) == pytest.approx(-0.5)
    assert progress_goal_reward(5.0, 4.9) == pytest.approx(0.4)
    assert progress_goal_reward(5.0, 4.0) == pytest.approx(0.5)  # clipped
    # Summed over a path it is the distance covered: every arriving path earns the same.
    assert sum(progress_goal_reward(d, d - 0.0625) for d in np.arange(5, 1, -0.0625)) == \
        pytest.approx(0.5 * 4 / 0.125)
    far = 5.0  # beyond the obstacle influence radius R_obs is 0
    r = _reward(far, far, False, 5.0, 4.9, 0.1, EnvOptions(goal_reward="progress"))
    assert r == pytest.approx(0.4)
    assert _reward(far, far, False, 5.0, 4.9, 0.1) == pytest.approx(0.5)  # the cone


def test_a_step_exactly_at_the_cone_angle_does_not_hang_on_rounding():
    # paper_fig7: heading 45 degrees to an axis-aligned wall, the clearance changes by
    # s cos(45 deg) up to the last bits of the physics: both roundings give one class.
    step = 0.125
    exact = -step * math.cos(math.radians(45.0))
    for ulps in range(-4, 5):
        change = exact + ulps * 1.4e-17
        assert rw.obstacle_reward(0.5, 0.5 + change, False, step_length=step, cone=45.0) == 0.0
        assert rw.goal_reward(5.0, 5.0 + change, step_length=step, cone=45.0) == 0.0
    # A micrometre past the cone edge is a real movement toward.
    assert rw.obstacle_reward(0.5, 0.5 + exact - 1e-6, False, step_length=step) == -0.4


def test_the_tie_band_is_closed_and_the_progress_reading_clipped_on_both_sides():
    t = rw.movement_threshold(0.0, 45.0, 0.01) + rw.TIE_TOLERANCE
    assert rw.movement(-t, 0.0, 45.0, 0.01) == 0 and rw.movement(t, 0.0, 45.0, 0.01) == 0
    assert rw.movement(-1.001 * t, 0.0, 45.0, 0.01) == -1
    assert rw.movement(1.001 * t, 0.0, 45.0, 0.01) == 1
    assert rw.progress_goal_reward(5.0, 6.0) == pytest.approx(-0.5)  # 8 steps away: clipped


def test_paper_reward_reads_every_option_it_names():
    far = 5.0  # R_obs = 0 beyond the influence radius
    # no step length: the threshold is the dead band alone (a 0.01 m change counts)
    before = Measure((0.0, 0.0, 0.0), far, 5.0, False, 5.0)
    after = Measure((0.0, 0.0, 0.0), far, 4.99, False, 4.99)
    assert rw.paper_reward(before, after) == pytest.approx(0.5)
    assert _reward(2.0, 1.9, False, 5.0, 5.0, 0.0, EnvOptions(influence=3.0)) == \
        pytest.approx(-0.4)
    band = EnvOptions(dead_band=0.05)  # both terms read it
    assert _reward(0.5, 0.47, False, 5.0, 5.0, 0.0, band) == 0.0
    assert _reward(far, far, False, 5.0, 4.97, 0.0, band) == 0.0
    assert _reward(0.5, 0.47, False, 5.0, 5.0) == pytest.approx(-0.4)  # the default band
    for reading in ("progress", "geodesic"):  # geodesic: progress along the task's distance
        opts = EnvOptions(goal_reward=reading, progress_step=0.25)
        assert _reward(far, far, False, 5.0, 4.9, 0.1, opts) == pytest.approx(0.2)
