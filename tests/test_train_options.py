"""The training options (qoselm_mj.training.options): one table of the [train] settings
that the run configuration builds its defaults from and checks a run's [train] by."""

import pytest

from qoselm_mj import config
from qoselm_mj.config import ConfigError, resolve
from qoselm_mj.training.options import (
    TRAIN_DEFAULTS,
    TRAIN_OPTIONS,
    check_train,
    options_table,
)

# The [train] defaults as config.py wrote them before they moved to training.options,
# literally: values, types and order (a saved config.toml writes them in this order).
OLD_TRAIN_DEFAULTS = {"greedy_eval": True, "save_trajectories": True,
                      "stop_on_convergence": False, "init_from": "", "random_obstacles": 0,
                      "arena_seed": 0, "tensorboard": "", "hold_greedy": False}


def _typed(d):
    return [(k, type(v), v) for k, v in d.items()]


def test_the_defaults_are_the_old_table():
    assert _typed(TRAIN_DEFAULTS) == _typed(OLD_TRAIN_DEFAULTS)
    assert _typed(config.TRAIN_DEFAULTS) == _typed(OLD_TRAIN_DEFAULTS)
    assert _typed(resolve("q-oselm")["train"]) == _typed(OLD_TRAIN_DEFAULTS)
    assert list(TRAIN_OPTIONS) == list(OLD_TRAIN_DEFAULTS)
    assert all(o.doc for o in TRAIN_OPTIONS.values())
    check_train(TRAIN_DEFAULTS)  # the defaults pass their own check


@pytest.mark.parametrize("key, value, message", [
    ("random_obstacles", 201, "train.random_obstacles must be in [0, 200], got 201"),
    ("random_obstacles", -1, "train.random_obstacles must be in [0, 200], got -1"),
    ("arena_seed", -3, "train.arena_seed must be in [0, inf], got -3"),
])
def test_a_number_out_of_its_range_is_named(key, value, message):
    with pytest.raises(ValueError) as e:
        check_train(dict(TRAIN_DEFAULTS, **{key: value}))
    assert str(e.value) == message
    with pytest.raises(ConfigError) as e:  # the configuration's check is the table's
        resolve("q-oselm", sets=[f"train.{key}={value}"])
    assert str(e.value) == message


def test_the_ends_of_a_range_are_allowed():
    check_train(dict(TRAIN_DEFAULTS, random_obstacles=200, arena_seed=10**9))
    check_train(dict(TRAIN_DEFAULTS, random_obstacles=0))


def test_hold_greedy_needs_greedy_evaluations_of_one_arena():
    ok = dict(TRAIN_DEFAULTS, hold_greedy=True)
    check_train(ok)
    with pytest.raises(ValueError, match=r"^train\.hold_greedy needs train\.greedy_eval"):
        check_train(dict(ok, greedy_eval=False))
    with pytest.raises(ValueError, match=r"^train\.hold_greedy does not combine with "
                                         r"train\.random_obstacles > 0"):
        check_train(dict(ok, random_obstacles=3))
    check_train(dict(TRAIN_DEFAULTS, greedy_eval=False))  # without the hold: allowed
    with pytest.raises(ConfigError, match=r"^train\.hold_greedy needs"):
        resolve("q-oselm", sets=["train.hold_greedy=true", "train.greedy_eval=false"])


def test_options_table_lists_every_setting():
    text = options_table()
    for name, o in TRAIN_OPTIONS.items():
        assert f"| `{name}` | {o.default!r} |" in text
    assert "| `random_obstacles` | 0 | boxes | [0, 200] |" in text
