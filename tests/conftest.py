"""Shared test helpers."""

import signal

from qoselm_mj.config import resolve
from qoselm_mj.training.train import train


def make_run(path, episodes=3, seed=0, time_limit=8.0):
    """A short TD run on paper_fig7 (a few seconds), for the render and report tests."""
    cfg = resolve("td", None, [f"env.time_limit={time_limit}"], scenario="paper_fig7",
                  episodes=episodes, seed=seed)
    return train(cfg, path, quiet=True)


def body_velocity(robot, wl, wr):
    """Ideal differential-drive forward speed and yaw rate of wheel speeds (wl, wr) for a
    world.robot.RobotInfo: the inverse of its wheel_speeds, for the tests."""
    v = robot.wheel_radius * (wl + wr) / 2
    omega = robot.wheel_radius * (wr - wl) / (2 * robot.half_track)
    return v, omega


class TwoNumbers:
    """A feature map for tests: the observation is 2 numbers, taken as they are."""

    n_features = 2

    def __call__(self, obs):
        import numpy as np

        return np.asarray(obs, float)


class NActions:
    """An action set for tests: n actions, no commands."""

    def __init__(self, n: int):
        self.n = n

    def __len__(self):
        return self.n


def bare_q_oselm(cfg: dict, n_actions: int):
    """A QOSELMAgent on TwoNumbers and NActions(n_actions), for tests of its learning rules
    without an environment."""
    from qoselm_mj.learn.agents.q_oselm import QOSELMAgent

    return QOSELMAgent(cfg, None, 1.0, seed=0, features=TwoNumbers(), actions=NActions(n_actions))


def pytest_configure(config):
    """Ctrl-C raises KeyboardInterrupt in the tests, also when pytest was started where
    SIGINT is ignored (a background job, `nohup`): the Ctrl-C tests send real SIGINTs,
    and the children they start inherit an ignored SIGINT but not a handler."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The hostile-input suite's counts (tests/test_hostile.py), printed in every log."""
    c = getattr(config, "_hostile_counts", None)
    if c:
        terminalreporter.write_line(
            f"hostile inputs: {c['tried']} tried, {c['handled']} handled, "
            f"{c['traceback']} tracebacks, {c['silent wrong result']} silent wrong results, "
            f"{c['data loss']} data loss, {c['code execution']} code execution, "
            f"{c['segfault']} segfaults, {c['hang']} hangs")


def counted_image_env():
    """An 84x84x3 image-observation Gymnasium env that records each reset / step call:
    (env, calls).  For the tests that a learner refuses such an input before using it."""
    import gymnasium as gym
    import numpy as np
    from gymnasium import spaces

    calls = []

    class Img(gym.Env):
        observation_space = spaces.Box(0, 255, (84, 84, 3), np.uint8)
        action_space = spaces.Discrete(3)

        def reset(self, seed=None, options=None):
            calls.append("reset")
            return np.zeros((84, 84, 3), np.uint8), {}

        def step(self, a):
            calls.append("step")
            return np.zeros((84, 84, 3), np.uint8), 0.0, False, True, {}

    return Img(), calls
