"""The environment's options (qoselm_mj.world.options): one table that the run
configuration, load(), the task and the reward all read."""

import dataclasses
import math

import numpy as np
import pytest

import qoselm_mj
from qoselm_mj import config
from qoselm_mj.config import ConfigError, resolve
from qoselm_mj.world.options import ENV_DEFAULTS, ENV_OPTIONS, EnvOptions, options_table

INF, NAN = math.inf, math.nan


def test_the_table_is_the_type_and_the_config_defaults():
    assert [f.name for f in dataclasses.fields(EnvOptions)] == list(ENV_OPTIONS)
    assert EnvOptions().as_dict() == ENV_DEFAULTS == config.ENV_DEFAULTS
    assert resolve("td")["env"] == ENV_DEFAULTS
    assert not hasattr(config, "_RANGES")  # no second table (of any section)
    for o in ENV_OPTIONS.values():
        assert o.doc and (o.unit or o.choices), o.name
        assert o.problem(o.default) is None, o.name


def test_every_angle_is_in_degrees():
    units = {name: o.unit for name, o in ENV_OPTIONS.items()}
    assert {n for n, u in units.items() if u == "deg"} == {"fov", "goal_cone",
                                                             "obstacle_cone", "heading_noise"}
    assert ENV_OPTIONS["heading_noise"].high == 180  # a half turn, not pi


@pytest.mark.parametrize("name,value,words", [
    ("time_limit", 0, "time_limit must be in (0, inf], got 0"),
    ("time_limit", -1.0, "time_limit must be in (0, inf]"),
    ("time_limit", NAN, "time_limit must be a finite number"),
    ("time_limit", -INF, "time_limit must be a finite number"),
    ("time_limit", "10", "time_limit must be a number"),
    ("time_limit", True, "time_limit must be a number"),
    ("control_timestep", 11.0, "control_timestep must be in (0, 10]"),
    ("control_timestep", 0.123, "control_timestep must be a multiple of the 0.005 s"),
    ("n_beams", 0, "n_beams must be in [1, 360], got 0"),
    ("n_beams", 361, "n_beams must be in [1, 360]"),
    ("n_beams", 1.5, "n_beams must be an integer in [1, 360]"),
    ("n_beams", True, "n_beams must be an integer"),
    ("n_beams", np.bool_(True), "n_beams must be an integer"),
    ("fov", 0.0, "fov must be in (0, 360]"),
    ("cutoff", INF, "cutoff must be a finite number in (0, inf)"),
    ("dead_band", -1e-9, "dead_band must be in [0, inf)"),
    ("goal_cone", 90.5, "goal_cone must be in [0, 90]"),
    ("obstacle_cone", -1, "obstacle_cone must be in [0, 90]"),
    ("heading_noise", 181, "heading_noise must be in [0, 180]"),
    ("heading_noise", INF, "heading_noise must be a finite number"),
    ("goal_bonus", NAN, "goal_bonus must be a finite number"),
    ("goal_reward", "x", "goal_reward must be one of cone, progress, geodesic, got 'x'"),
    ("goal_reward", 1, "goal_reward must be one of"),
    ("progress_step", 0.0, "progress_step must be in (0, inf)"),
])
def test_a_bad_value_names_its_option(name, value, words):
    with pytest.raises(ValueError) as e:
        EnvOptions(**{name: value})
    assert str(e.value).startswith(words)
    with pytest.raises(ValueError, match=f"^{name} "):
        EnvOptions.of({name: value})


@pytest.mark.parametrize("name,value", [
    ("time_limit", INF), ("n_beams", 1), ("n_beams", 360), ("n_beams", np.int64(8)),
    ("fov", 360), ("fov", np.float32(90.0)), ("dead_band", 0.0), ("goal_cone", 0),
    ("goal_cone", 90), ("heading_noise", 180), ("goal_bonus", -5.0),
    ("control_timestep", 0.005), ("control_timestep", 10.0), ("goal_reward", "geodesic"),
])
def test_the_ends_of_each_range_and_inf_where_it_is_a_value(name, value):
    opts = EnvOptions.of({name: value})
    got = getattr(opts, name)
    assert got == value and type(got) is type(ENV_DEFAULTS[name])  # the default's type


def test_of_names_unknown_keys_and_replace_checks_again():
    with pytest.raises(TypeError, match="unknown env option.*bogus"):
        EnvOptions.of({"bogus": 1})
    o = EnvOptions.of(influence=0.3)
    assert o.replace(cutoff=2.0) == EnvOptions(influence=0.3, cutoff=2.0)
    with pytest.raises(ValueError, match="^cutoff "):
        o.replace(cutoff=-2.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.influence = 2.0


@pytest.mark.parametrize("sets,words", [
    (["env.time_limit=0"], "env.time_limit must be in (0, inf]"),
    (["env.time_limit=inf"], "env.time_limit: expected a finite number"),  # config: finite
    (["env.heading_noise=200"], "env.heading_noise must be in [0, 180]"),
    (["env.control_timestep=20.0"], "env.control_timestep must be in (0, 10]"),
    (["env.control_timestep=0.123"], "env.control_timestep must be a multiple"),
    (['env.goal_reward="x"'], "env.goal_reward must be one of cone, progress, geodesic"),
    (["env.n_beams=0"], "env.n_beams must be in [1, 360]"),
    (["env.bogus=1"], "unknown key env.bogus"),
])
def test_config_errors_name_the_key(sets, words):
    with pytest.raises(ConfigError) as e:
        resolve("td", None, sets)
    assert words in str(e.value)


def test_load_takes_the_options_whole_or_as_keywords():
    env = qoselm_mj.load("paper_fig7", options=EnvOptions(n_beams=8, time_limit=2.0),
                         influence=0.5)
    assert env.task.options == EnvOptions(n_beams=8, time_limit=2.0, influence=0.5)
    assert env.physics._ix().n_beams == 8
    assert qoselm_mj.load("paper_fig7", time_limit=INF).task.options.time_limit == INF
    with pytest.raises(TypeError, match="unknown env option.*bogus"):
        qoselm_mj.load("paper_fig7", bogus=1)
    with pytest.raises(TypeError, match="options must be an EnvOptions"):
        qoselm_mj.load("paper_fig7", options=3)


def test_heading_noise_is_degrees_in_load_as_in_the_config():
    def start_yaws(**kw):
        env = qoselm_mj.load("paper_fig7", seed=5, **kw)
        out = []
        for _ in range(20):
            env.reset()
            out.append(env.physics.robot_pose()[2])
        return np.array(out)

    yaw0 = qoselm_mj.load("paper_fig7").task.scenario.start[2]
    spread = np.abs(np.angle(np.exp(1j * (start_yaws(heading_noise=10.0) - yaw0))))
    assert spread.max() <= math.radians(10.0) + 1e-9
    assert spread.max() > math.radians(5.0)  # 20 draws of U(-10, 10) degrees: some beyond 5


def test_options_table_lists_every_option_with_its_range():
    text = options_table()
    for name, o in ENV_OPTIONS.items():
        assert f"`{name}`" in text
    assert "(0, inf]" in text and "cone / progress / geodesic" in text
