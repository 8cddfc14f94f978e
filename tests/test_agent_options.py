"""The agents' options (qoselm_mj.learn.options): one table of the [agent] settings that
the run configuration, the learners and the agents all read, and one check."""

import copy
import dataclasses
import math

import numpy as np
import pytest

from qoselm_mj import config
from qoselm_mj.config import ConfigError, resolve
from qoselm_mj.learn.agents import make_agent
from qoselm_mj.learn.elm import ACTIVATIONS
from qoselm_mj.learn.options import (
    AGENT_OPTIONS,
    ALGO_KEYS,
    ALGOS,
    AgentOptions,
    agent_defaults,
    check_settings,
    option,
    options_table,
)
from qoselm_mj.world.actions import ACTION_SETS

# The [agent] defaults as config.py wrote them before they moved to learn.options (commit
# e381c8e), literally: the reference the table must reproduce, values, types and order.
_COMMON = {"gamma": 0.95, "kappa": 0.7, "actions": "arc3", "epsilon_start": 0.2,
           "epsilon_end": 0.0, "epsilon_decay_episodes": 10}
_ELM_INPUT = {"features": "sectors", "n_sectors": 5, "sector_span": 180.0, "near": 1.5}
_Q_OSELM = {**_COMMON, **_ELM_INPUT, "n_hidden": 32, "activation": "sigmoid", "alpha": 0.01,
            "init": "ridge", "weight_scale": 1.0, "rbf_width": 1.0, "forgetting": 1.0,
            "target": "max", "target_sync": 100, "q_offset": 0.0, "episode_refit": True,
            "refit_rounds": 5, "trace_lambda": 0.0, "return_floor": "none",
            "greedy_average": 0.0, "max_samples": 6000}
_SWARM = {"n_particles": 70, "pso_iterations": 10, "c1": 2.0, "c2": 2.0, "inertia_start": 0.9,
          "inertia_end": 0.4, "weight_bound": 1.0}
OLD_AGENT_DEFAULTS = {
    "q-oselm": _Q_OSELM,
    "pso-elm": {**_Q_OSELM, **_SWARM, "swarm_every": 1, "swarm_patience": 0, "swarm_tol": 0.0,
                "swarm_samples": 0},
    "q-oselm-loo": {**_Q_OSELM, "n_hidden": 256, "loo_alpha_min": 1e-4, "loo_alpha_max": 100.0,
                    "loo_alphas": 13},
    "q-oselm-ensemble": {**_Q_OSELM, "n_members": 5, "ensemble_explore": "member"},
    "pso-elm-batch": {**_COMMON, **_ELM_INPUT, **_SWARM, "n_hidden": 64, "activation": "sigmoid",
                      "alpha": 0.01, "validation_fraction": 0.3, "max_samples": 6000,
                      "target": "max", "pso_rounds": 2, "fit_rounds": 0, "q_offset": 0.0},
    "td": {**_COMMON, "epsilon_start": 0.3, "epsilon_decay_episodes": 60, "target": "max",
           "bearing_bins": 8, "range_near": 0.45, "range_mid": 1.0, "q_init": 0.01},
}
OLD_ALGOS = ("q-oselm", "pso-elm", "pso-elm-batch", "td", "q-oselm-loo", "q-oselm-ensemble")


def _typed(d):
    return [(k, type(v), v) for k, v in d.items()]


@pytest.mark.parametrize("algo", OLD_ALGOS)
def test_the_defaults_are_the_old_table(algo):
    old = OLD_AGENT_DEFAULTS[algo]
    assert _typed(agent_defaults(algo)) == _typed(old)  # values, types and key order
    assert _typed(config.AGENT_DEFAULTS[algo]) == _typed(old)
    assert _typed(resolve(algo)["agent"]) == _typed(old)
    assert _typed(AgentOptions(algo)) == _typed(old)  # its mapping is the [agent] section
    assert list(ALGO_KEYS[algo]) == list(old)


def test_every_key_has_one_row_and_config_no_second_table():
    assert ALGOS == config.ALGOS == OLD_ALGOS
    assert set(AGENT_OPTIONS) == set().union(*map(set, OLD_AGENT_DEFAULTS.values()))
    assert not hasattr(config, "_RANGES")
    assert not hasattr(config, "_CHOICES")
    for o in AGENT_OPTIONS.values():
        assert o.doc, o.name
        for algo in ALGOS:
            if o.name in ALGO_KEYS[algo]:
                assert option(algo, o.name).problem(agent_defaults(algo)[o.name]) is None


def _finite_ends():
    for o in AGENT_OPTIONS.values():
        if o.choices or o.choices_from or isinstance(o.default, bool):
            continue
        for end, is_open, sign in ((o.low, o.low_open, -1), (o.high, o.high_open, 1)):
            if math.isfinite(end):
                step = 1 if isinstance(o.default, int) else 1e-9 * max(1.0, abs(end))
                yield o.name, type(o.default)(end), is_open, type(o.default)(end + sign * step)


@pytest.mark.parametrize("name,end,is_open,beyond", list(_finite_ends()))
def test_each_end_of_each_range(name, end, is_open, beyond):
    o = AGENT_OPTIONS[name]
    if is_open:
        with pytest.raises(ValueError, match=rf"^agent\.{name} must be in "):
            o.canonical(end)
    else:
        assert o.canonical(end) == end
    with pytest.raises(ValueError, match=rf"^agent\.{name} must be in "):
        o.canonical(beyond)


@pytest.mark.parametrize("algo,sets,words", [
    # today's wording (the ends as the table writes them, an unbounded one as inf)
    ("q-oselm", ["agent.gamma=1.0"], "agent.gamma must be in (0, 1), got 1.0"),
    ("q-oselm", ["agent.gamma=0"], "agent.gamma must be in (0, 1), got 0.0"),
    ("q-oselm", ["agent.kappa=1.5"], "agent.kappa must be in (0, 1], got 1.5"),
    ("q-oselm", ["agent.epsilon_decay_episodes=-1"],
     "agent.epsilon_decay_episodes must be in [0, inf], got -1"),
    ("q-oselm", ["agent.n_hidden=4097"], "agent.n_hidden must be in [1, 4096], got 4097"),
    ("q-oselm", ["agent.alpha=-1"], "agent.alpha must be in [0, 1000000.0], got -1.0"),
    ("q-oselm", ["agent.max_samples=0"], "agent.max_samples must be in [1, 10000000], got 0"),
    ("q-oselm", ["agent.greedy_average=1.0"], "agent.greedy_average must be in [0, 1), got 1.0"),
    ("pso-elm-batch", ["agent.validation_fraction=1.0"],
     "agent.validation_fraction must be in [0, 1), got 1.0"),
    ("q-oselm-ensemble", ["agent.n_members=65"], "agent.n_members must be in [1, 64], got 65"),
    ("q-oselm-loo", ["agent.loo_alpha_min=0"], "agent.loo_alpha_min must be in (0, 1000000.0]"),
    ("td", ["agent.range_near=0"], "agent.range_near must be in (0, inf], got 0.0"),
    ("q-oselm", ['agent.target="x"'], "agent.target must be one of max, sarsa, got 'x'"),
    ("q-oselm", ['agent.return_floor="x"'],
     "agent.return_floor must be one of none, terminal, any, auto, success, got 'x'"),
    ("q-oselm", ['agent.actions="x"'], "agent.actions must be one of arc3, arc5, got 'x'"),
    ("q-oselm", ['agent.activation="x"'],
     "agent.activation must be one of sigmoid, tanh, relu, sin, identity, rbf, got 'x'"),
    ("pso-elm", ['agent.activation="rbf"'],
     "agent.activation must be one of sigmoid, tanh, relu, sin, identity, got 'rbf'"),
    # the rules that tie two settings together
    ("q-oselm", ["agent.alpha=0"], "agent.alpha = 0 needs agent.init = 'paper' (the ridge "
     "start P0 = I/alpha needs alpha > 0)"),
    ("q-oselm-loo", ["agent.loo_alpha_min=1", "agent.loo_alpha_max=0.1"],
     "agent.loo_alpha_max must be at least agent.loo_alpha_min"),
    ("q-oselm-ensemble", ['agent.init="paper"'],
     "agent.init: q-oselm-ensemble supports 'ridge' only"),
    ("td", ["agent.range_mid=0.45"], "agent.range_mid must be larger than agent.range_near"),
])
def test_config_errors_are_the_options_messages(algo, sets, words):
    with pytest.raises(ConfigError) as e:
        resolve(algo, None, sets)
    assert str(e.value) == words or str(e.value).startswith(words + ",")
    # the same message from the options type and from an agent built from a plain dict
    values = config.merge(config.defaults(algo), config.parse_sets(sets), "--set")["agent"]
    with pytest.raises(ValueError) as e2:
        AgentOptions(algo, values)
    assert str(e2.value) == str(e.value)
    with pytest.raises(ValueError) as e3:
        make_agent(algo, values, np.linspace(-math.pi, math.pi, 16, endpoint=False), 4.0, 0)
    assert str(e3.value) == str(e.value)


@pytest.mark.parametrize("algo", ALGOS)
def test_each_choice_is_accepted(algo):
    for name in ALGO_KEYS[algo]:
        row = option(algo, name)
        for choice in row.choices:
            if name == "init" and algo == "q-oselm-ensemble" and choice != "ridge":
                continue  # the ensemble's rule, below
            assert AgentOptions(algo, {name: choice})[name] == choice
    assert option(algo, "actions").choices == tuple(ACTION_SETS)


def test_rbf_only_where_the_hidden_layer_has_it():
    for algo in ALGOS:
        if "activation" not in ALGO_KEYS[algo]:
            continue
        want = tuple(ACTIVATIONS) + (("rbf",) if algo in ("q-oselm", "q-oselm-loo") else ())
        assert option(algo, "activation").choices == want
        if "rbf" in want:
            assert AgentOptions(algo, activation="rbf").activation == "rbf"
        else:
            with pytest.raises(ValueError, match="^agent.activation must be one of"):
                AgentOptions(algo, activation="rbf")


def test_the_rules_hold_at_their_edges():
    assert AgentOptions("q-oselm", alpha=0.0, init="paper").alpha == 0.0
    assert AgentOptions("pso-elm-batch", alpha=0.0).alpha == 0.0  # no ridge start there
    assert AgentOptions("q-oselm-loo", loo_alpha_min=1.0, loo_alpha_max=1.0).loo_alphas == 13
    for algo in ("q-oselm", "pso-elm", "q-oselm-loo", "q-oselm-ensemble"):
        with pytest.raises(ValueError, match="^agent.alpha = 0 needs"):
            AgentOptions(algo, alpha=0.0)
    with pytest.raises(ValueError, match="^agent.range_mid must be larger"):
        AgentOptions("td", range_near=2.0)
    assert AgentOptions("td", range_mid=0.4500001).range_mid == 0.4500001


def test_the_type_is_frozen_checked_and_converts():
    o = AgentOptions("q-oselm", {"n_hidden": np.int64(64)}, gamma=np.float32(0.5))
    assert type(o.n_hidden) is int and o["n_hidden"] == 64 and type(o.gamma) is float
    assert dict(o) == o.as_dict() == dict(agent_defaults("q-oselm"), n_hidden=64, gamma=0.5)
    assert o.replace(n_hidden=32) == AgentOptions("q-oselm", gamma=0.5)
    assert AgentOptions.of("td") == AgentOptions("td") != AgentOptions("q-oselm")
    assert hash(AgentOptions("td")) == hash(AgentOptions("td"))
    assert copy.deepcopy(o) == copy.copy(o) == o
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.n_hidden = 3
    with pytest.raises(TypeError):
        o["n_hidden"] = 3
    with pytest.raises(AttributeError, match="bearing_bins"):
        o.bearing_bins  # noqa: B018 (a td setting)
    with pytest.raises(TypeError, match="unknown agent option.*bearing_bins.*for algo q-oselm"):
        AgentOptions("q-oselm", bearing_bins=3)
    with pytest.raises(ValueError, match="unknown algorithm 'dqn'"):
        AgentOptions("dqn")
    for name, bad, words in [("n_hidden", 64.5, "must be an integer in [1, 4096]"),
                             ("n_hidden", True, "must be an integer"),
                             ("gamma", "0.5", "must be a number"),
                             ("gamma", math.nan, "must be a finite number in (0, 1)"),
                             ("episode_refit", 1, "must be true or false, got 1"),
                             ("target", 1, "must be one of max, sarsa, got 1")]:
        with pytest.raises(ValueError) as e:
            AgentOptions("q-oselm", {name: bad})
        assert str(e.value).startswith(f"agent.{name} {words}")
    assert AgentOptions("q-oselm", episode_refit=np.bool_(False)).episode_refit is False


def test_check_settings_reads_the_keys_the_algorithm_has():
    check_settings("q-oselm", {"n_members": 0, "gamma": 0.5})  # not a q-oselm key
    check_settings("td", {"gamma": 0.5})  # a part: the rules of what it holds
    with pytest.raises(ValueError, match=r"^agent.gamma must be in \(0, 1\)"):
        check_settings("td", {"gamma": 1.5})
    with pytest.raises(ValueError, match="^agent.range_mid must be larger"):
        check_settings("td", {"range_near": 1.0, "range_mid": 1.0})


def test_the_agents_check_a_plain_dict_with_the_same_rules():
    angles = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    for algo, bad, words in [
        ("q-oselm", {"greedy_average": 1.0}, "agent.greedy_average must be in [0, 1)"),
        ("q-oselm-ensemble", {"n_members": 0}, "agent.n_members must be in [1, 64], got 0"),
        ("q-oselm-ensemble", {"ensemble_explore": "x"}, "agent.ensemble_explore must be one of"),
        ("q-oselm-loo", {"loo_alphas": 0}, "agent.loo_alphas must be in [1, 200], got 0"),
        ("td", {"range_mid": 0.1}, "agent.range_mid must be larger than agent.range_near"),
    ]:
        with pytest.raises(ValueError) as e:
            make_agent(algo, dict(agent_defaults(algo), **bad), angles, 4.0, 0)
        assert str(e.value).startswith(words), algo
    ag = make_agent("q-oselm", agent_defaults("q-oselm"), angles, 4.0, 0)
    with pytest.raises(ValueError, match=r"^agent.forgetting must be in \(0, 1\]"):
        ag.apply_config(dict(agent_defaults("q-oselm"), forgetting=0.0))
    assert ag.cfg["forgetting"] == 1.0  # refused before anything was taken


def test_options_table_lists_every_setting():
    text = options_table()
    for name in AGENT_OPTIONS:
        assert f"`{name}`" in text
    assert "| `n_hidden` | 32 (pso-elm-batch: 64, q-oselm-loo: 256) | nodes | [1, 4096] |" in text
    assert "none / terminal / any / auto / success" in text
