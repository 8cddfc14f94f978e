"""[train] hold_greedy: the run's model is the last agent whose greedy evaluation reached the
goal (training.hold), while learning goes on untouched."""

import csv
from pathlib import Path

import numpy as np
import pytest

from qoselm_mj.cli import main
from qoselm_mj.config import ConfigError, resolve
from qoselm_mj.training.evaluate import SavedAgent, evaluate
from qoselm_mj.training.rundir import METRIC_FIELDS
from qoselm_mj.training.train import train

GREEDY = [f for f in METRIC_FIELDS if f.startswith("greedy_")]
TRAINING = [f for f in METRIC_FIELDS if not f.startswith("greedy_") and f != "wall_s"]


def _rows(run):
    with open(Path(run.path) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _cfg(seed, episodes, hold, sets=()):
    return resolve("q-oselm", None, list(sets) + [f"train.hold_greedy={str(hold).lower()}"],
                   scenario="paper_fig7", episodes=episodes, seed=seed)


# Seed 111 on paper_fig7 (default time limit): episode 1's greedy evaluation succeeds, the
# learning agent's after episode 2 collides (measured; the test checks it happens).
def test_a_failing_evaluation_is_the_held_models(tmp_path):
    off = _rows(train(_cfg(111, 2, False), tmp_path / "off", quiet=True))
    run = train(_cfg(111, 2, True), tmp_path / "on", quiet=True)
    on = _rows(run)
    assert [r["greedy_success"] for r in off] == ["1", "0"]  # the premise
    assert [r["greedy_held"] for r in on] == ["0", "1"]
    for a, b in zip(off, on):
        assert [a[k] for k in TRAINING] == [b[k] for k in TRAINING]  # learning untouched
    assert [on[0][k] for k in GREEDY] == [off[0][k] for k in GREEDY]  # the candidate's own
    # episode 2's evaluation is the held model's (episode 1's agent, the same arena and
    # start: its route again)
    assert [on[1][k] for k in GREEDY] == [off[0][k] for k in GREEDY]
    # the run's model is the held one; its learning agent is the one that collided
    saved = SavedAgent(run.path)
    assert saved.held
    assert evaluate(str(run.path))["success_rate"] == 1.0
    assert evaluate(str(tmp_path / "off"))["success_rate"] == 0.0
    # the recorded greedy trajectory is the held model's: episode 1's route, step for step
    first, second = run.load_episode(1), run.load_episode(2)
    assert np.array_equal(first["greedy_qpos"], second["greedy_qpos"])
    assert str(second["greedy_outcome"]) == "success"


def test_training_is_the_same_run_without_the_option_under_start_noise(tmp_path):
    # seed 0 with start noise: held evaluations in episodes 2 and 3 (measured), each an
    # extra episode whose random start must not move the next training episode's
    sets = ["env.start_noise=0.05"]
    off = _rows(train(_cfg(0, 4, False, sets), tmp_path / "off", quiet=True))
    on = _rows(train(_cfg(0, 4, True, sets), tmp_path / "on", quiet=True))
    assert any(r["greedy_held"] == "1" for r in on)
    assert [[r[k] for k in TRAINING] for r in off] == [[r[k] for k in TRAINING] for r in on]
    for a, b in zip(off, on):
        if b["greedy_held"] == "0":
            assert [a[k] for k in GREEDY] == [b[k] for k in GREEDY]
        else:
            assert a["greedy_success"] == "0"  # only a failing candidate is replaced


def test_resume_holds_the_same_model(tmp_path):
    # seed 111: the candidate after episode 8 collides, episode 7's succeeded (measured), so
    # episode 8's evaluation needs the held model the checkpoint of episode 7 kept
    whole = train(_cfg(111, 8, True), tmp_path / "whole", quiet=True)
    assert [r["greedy_held"] for r in _rows(whole)][6:] == ["0", "1"]  # the premise
    part = train(_cfg(111, 8, True), tmp_path / "part", quiet=True, stop_after=7)
    assert len(_rows(part)) == 7 and "held_agent" in part.load_checkpoint()
    resumed = train(_cfg(111, 8, True), tmp_path / "part", quiet=True, resume=True)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    assert strip(_rows(resumed)) == strip(_rows(whole))
    a, b = evaluate(str(resumed.path)), evaluate(str(whole.path))
    assert {**a, "run": ""} == {**b, "run": ""}


def test_resume_rewrites_a_damaged_episode_of_a_held_evaluation(tmp_path, capsys):
    # episode 2 of seed 111 is a held evaluation: the replay that rewrites a damaged episode
    # file must hold its models as the run did, or it would not reproduce the row
    run = train(_cfg(111, 2, True), tmp_path / "r", quiet=True)
    good = run.load_episode(2)
    (run.path / "episodes" / "000002.npz").write_bytes(b"PK\x03\x04 not a zip")
    train(_cfg(111, 3, True), tmp_path / "r", quiet=True, resume=True)
    assert "rewrote damaged episode file(s) 2" in capsys.readouterr().err
    again = run.load_episode(2)
    assert good.keys() == again.keys()
    assert all(np.array_equal(good[k], again[k]) for k in good)


def test_without_the_option_nothing_changes(tmp_path):
    run = train(_cfg(111, 2, False), tmp_path / "r", quiet=True)
    with open(run.path / "metrics.csv", newline="") as f:
        assert csv.DictReader(f).fieldnames == list(METRIC_FIELDS)
    assert not SavedAgent(run.path).held
    assert "held_agent" not in run.load_checkpoint()


@pytest.mark.parametrize("sets,word", [
    (["train.greedy_eval=false"], "greedy_eval"),
    (["train.random_obstacles=4"], "random_obstacles"),
])
def test_refused_where_it_has_no_meaning(tmp_path, capsys, sets, word):
    with pytest.raises(ConfigError, match=f"train.hold_greedy.*{word}"):
        resolve("q-oselm", None, sets + ["train.hold_greedy=true"], scenario="paper_fig7")
    out = tmp_path / "r"
    argv = ["train", "--algo", "q-oselm", "--episodes", "1", "--out", str(out), "--quiet",
            "--set", "train.hold_greedy=true"] + [a for s in sets for a in ("--set", s)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "train.hold_greedy" in err and word in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("held,words", [
    ("x", "its held_agent does not fit"),
    ({"W": np.zeros((3, 3))}, "its held_agent does not fit"),
])
def test_a_crafted_held_model_is_refused_in_one_line(tmp_path, capsys, held, words):
    from qoselm_mj import statefile

    run = train(_cfg(111, 2, True), tmp_path / "r", quiet=True)
    state = run.load_checkpoint()
    state["held_agent"] = held if isinstance(held, str) else {**state["held_agent"], **held}
    statefile.save(run.path / "checkpoint.npz", state)
    (run.path / "manifest.json").unlink()  # (a manifest would refuse the edit first)
    metrics = (run.path / "metrics.csv").read_bytes()
    for argv in (["evaluate", str(run.path)],
                 ["train", "--out", str(run.path), "--resume", "--episodes", "3", "--quiet"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1
    assert (run.path / "metrics.csv").read_bytes() == metrics
