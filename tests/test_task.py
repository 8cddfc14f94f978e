"""The dm_control navigation task: observations, reward, termination, conformance."""

import math
import unittest

import dm_env
import numpy as np
import pytest
from dm_env import test_utils

import qoselm_mj
from qoselm_mj.world.scenario import load_scenario, scenario_xml
from qoselm_mj.world.task import Physics


def _scenario(tmp_path, name, obstacles=(), start=(1.0, 5.0, 0.0), goal=(9.0, 5.0),
              goal_radius=0.3, arena=(0, 0, 10, 10)):
    p = tmp_path / f"{name}.xml"
    p.write_text(scenario_xml(name, arena, obstacles, start, goal, goal_radius))
    return load_scenario(p)


def _drive(env, action, max_steps=1000):
    steps = []
    ts = env.reset()
    for _ in range(max_steps):
        ts = env.step(action)
        steps.append(ts)
        if ts.last():
            break
    return steps


def test_collision_ends_with_discount_zero_and_restarts_at_start(tmp_path):
    # A box straight ahead, 1.5 m from the start.
    sc = _scenario(tmp_path, "wall_ahead", [("block", (3.0, 5.0), (0.5, 2.0), 0.0)])
    env = qoselm_mj.load(sc)
    steps = _drive(env, [12.0, 12.0])
    last = steps[-1]
    assert last.last() and last.discount == 0.0
    assert env.task.outcome == "collision"
    assert env.physics.in_collision()
    assert last.reward == pytest.approx(-1.0 + 0.5)  # collision, still closer to the goal
    # Before the collision the robot was moving toward the box: -0.4 inside the influence.
    assert any(s.reward == pytest.approx(-0.4 + 0.5) for s in steps[:-1])
    # The next episode starts at the start pose again (paper sec. 2.5, Step 5).
    first = env.step([0.0, 0.0])
    assert first.first()
    x, y, yaw = env.physics.robot_pose()
    assert (x, y) == pytest.approx(sc.start[:2], abs=1e-9) and yaw == pytest.approx(0.0, abs=1e-9)


def test_reaching_the_goal_is_success_with_discount_zero(tmp_path):
    sc = _scenario(tmp_path, "open", start=(3.0, 5.0, 0.0), goal=(6.0, 5.0))
    env = qoselm_mj.load(sc)
    steps = _drive(env, [12.0, 12.0])
    last = steps[-1]
    assert last.last() and last.discount == 0.0
    assert env.task.outcome == "success"
    assert env.physics.goal_distance() <= sc.goal_radius
    # Open floor, straight at the goal: every step after the first gets R_goal = +0.5 and
    # no obstacle term (farther than the influence radius from the walls).
    assert all(s.reward == pytest.approx(0.5) for s in steps[1:])


def test_time_limit_is_a_cut_with_discount_one(tmp_path):
    sc = _scenario(tmp_path, "open2")
    env = qoselm_mj.load(sc, time_limit=2.0)
    steps = _drive(env, [-5.0, 5.0])  # spin in place
    assert len(steps) == round(2.0 / env.control_timestep())
    assert steps[-1].last() and steps[-1].discount == 1.0
    assert env.task.outcome is None
    assert all(s.discount == 1.0 for s in steps)


def test_leaving_the_floor_counts_as_collision(tmp_path):
    # No walls: build a floor-only scenario by hand.
    p = tmp_path / "nowalls.xml"
    p.write_text("""<mujoco><worldbody>
      <geom name="floor" type="plane" size="2 2 0.1"/>
      <site name="start" pos="0 0 0"/><site name="goal" pos="-1.5 1.5 0" size="0.3"/>
    </worldbody></mujoco>""")
    env = qoselm_mj.load(str(p))
    steps = _drive(env, [12.0, 12.0])
    assert steps[-1].discount == 0.0 and env.task.outcome == "collision"
    assert abs(env.physics.robot_pose()[0]) >= 2.0


def test_observations(tmp_path):
    sc = _scenario(tmp_path, "obs", start=(2.0, 5.0, 90.0), goal=(8.0, 5.0))
    env = qoselm_mj.load(sc, cutoff=3.0)
    ts = env.reset()
    r = ts.observation["ranges"]
    assert r.shape == (16,) and np.all((r >= 0) & (r <= 1))
    # The robot faces +y.  Beam 12 (+90 deg, to its left) points along -x in the world and
    # meets the west wall 2 m away: 2/3 of the 3 m cutoff.  Beam 4 (-90 deg) points along
    # +x over 8 m of free floor: no hit within the cutoff, which reads 1.
    assert r[12] == pytest.approx(2.0 / 3.0, abs=0.01)
    assert r[4] == pytest.approx(1.0)
    dist, s, c = ts.observation["goal"]
    assert dist == pytest.approx(6.0)
    # The goal is to the robot's right: bearing -90 degrees.
    assert s == pytest.approx(-1.0) and c == pytest.approx(0.0, abs=1e-9)
    gv = env.physics.goal_vector()
    assert gv == pytest.approx([0.0, -6.0], abs=1e-9)
    spec = env.observation_spec()
    assert set(spec) == {"ranges", "goal"}
    assert env.action_spec().shape == (2,)
    assert env.action_spec().maximum[0] == pytest.approx(15.0)


def test_same_actions_same_episode():
    a = qoselm_mj.load("paper_fig7")
    b = qoselm_mj.load("paper_fig7")
    rng = np.random.default_rng(0)
    acts = rng.uniform(-15, 15, (150, 2))
    ta, tb = a.reset(), b.reset()
    for act in acts:
        ta, tb = a.step(act), b.step(act)
        assert ta.step_type == tb.step_type and ta.reward == tb.reward
        for k in ta.observation:
            assert np.array_equal(ta.observation[k], tb.observation[k])


def test_physics_accessors():
    env = qoselm_mj.load("paper_fig7")
    env.reset()
    p = env.physics
    assert isinstance(p, Physics)
    x, y, yaw = p.robot_pose()
    assert (x, y) == pytest.approx((1.0, 1.0)) and yaw == pytest.approx(math.radians(45))
    assert p.ranges().shape == (16,)
    assert np.all((p.ranges() == -1) | (p.ranges() > 0.15))
    assert p.goal_distance() == pytest.approx(math.hypot(8, 8))
    assert p.wheel_speeds() == pytest.approx([0, 0])
    assert not p.in_collision()


class NavigationConformanceTest(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's own conformance suite, with a sequence that ends episodes."""

    def make_object_under_test(self):
        return qoselm_mj.load("paper_fig7", time_limit=3.0)

    def make_action_sequence(self):
        # Straight ahead at full speed, then spinning: the 3 s time limit (12 control steps
        # of 0.25 s) or a collision ends an episode, and the sequence goes on into the next.
        for i in range(45):
            yield np.array([15.0, 15.0]) if i < 20 else np.array([-15.0, 15.0])

    def test_sequence_reaches_the_end_of_an_episode(self):
        self.environment.reset()
        kinds = [self.environment.step(a).step_type for a in self.make_action_sequence()]
        assert dm_env.StepType.LAST in kinds
        assert kinds[kinds.index(dm_env.StepType.LAST) + 1] == dm_env.StepType.FIRST


@pytest.mark.parametrize("legacy", [True, False])
def test_physics_step_is_dm_controls_step_bit_for_bit(legacy):
    # Physics.step computes the sensors at the last substep only and checks the warning
    # counters without dm_control's context manager: qpos, qvel and the rangefinders after
    # each decision must be those of dm_control's own step (the base class's), in either of
    # the step orders of dm_control's Environment(legacy_step=) (load() keeps its default).
    from dm_control import mujoco as dm_mujoco

    env = qoselm_mj.load("paper_pso14")
    ph = env.physics
    assert ph.legacy_step
    ph.legacy_step = legacy
    rng = np.random.default_rng(3)
    env.reset()
    state = ph.get_state().copy()
    ctrls = rng.uniform(-15, 15, (40, 2)) * 0.5 + 7.0
    ours, theirs = [], []
    for step in (Physics.step, dm_mujoco.Physics.step):
        ph.set_state(state)
        ph.forward()
        out = ours if step is Physics.step else theirs
        for c in ctrls:
            ph.data.ctrl[:] = c
            step(ph, 50)
            out.append(np.concatenate([ph.data.qpos, ph.data.qvel, ph.data.sensordata]))
    assert np.array_equal(np.array(ours), np.array(theirs))
    assert np.ptp(np.array(ours)[:, -ph.model.nsensor:]) > 0  # the readings did change


def test_physics_step_raises_dm_controls_physics_error(caplog):
    from dm_control.rl.control import PhysicsError

    env = qoselm_mj.load("paper_fig7")
    env.reset()
    ph = env.physics
    ph.data.qpos[:] = np.nan
    with pytest.raises(PhysicsError, match="Physics state is invalid. Warning\\(s\\) raised: "
                                           "mjWARN_BADQPOS"):
        ph.step(50)
    ph.reset()
    ph.data.qpos[:] = np.nan
    with ph.suppress_physics_errors():  # dm_control's: logged, not raised
        ph.step(50)
    assert "Physics state is invalid" in caplog.text
    ph.reset()
    ph.step(50)  # counters unchanged since the reset: no error
