"""`qoselm-mj sweep`: a grid of settings x seeds, run directories, the class table."""

import json

import pytest

from qoselm_mj.cli import main
from qoselm_mj.experiments.sweep import (
    GridError,
    grid_cells,
    parse_grid,
    parse_seeds,
    sweep,
)


def test_seeds_and_grid_parsing():
    assert parse_seeds("100-103") == [100, 101, 102, 103]
    assert parse_seeds("0,3,5-6") == [0, 3, 5, 6]
    for bad in ("5-3", "a", "1,1"):
        with pytest.raises(GridError):
            parse_seeds(bad)
    axes = parse_grid(["env.influence=1.0,0.3", "agent.n_hidden=16,32"])
    assert axes == [("env.influence", ["1.0", "0.3"]), ("agent.n_hidden", ["16", "32"])]
    cells = grid_cells(axes)
    assert len(cells) == 4 and cells[0] == ["env.influence=1.0", "agent.n_hidden=16"]
    assert grid_cells([]) == [[]]
    with pytest.raises(GridError):
        parse_grid(["env.influence"])
    with pytest.raises(GridError):
        parse_grid(["a=1", "a=2"])


def test_sweep_runs_every_cell_and_seed_and_reuses_them(tmp_path):
    out = tmp_path / "sw"
    doc = sweep(["q-oselm"], "paper_fig7", 2, [100, 101], ["env.influence=1.0,0.3"],
                ["agent.n_hidden=8"], out, jobs=1, progress=False)
    assert [r["cell"] for r in doc["table"]] == ["env.influence=1.0", "env.influence=0.3"]
    for row in doc["table"]:
        assert row["runs"] == 2
        assert row["optimal"] + row["near_optimal"] + row["sub_optimal"] + row["failures"] == 2
    res = json.loads((out / "results.json").read_text())
    assert len(res["runs"]) == 4
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 4
    cfg = (runs[0] / "config.toml").read_text()
    assert "n_hidden = 8" in cfg and "stop_on_convergence = true" in cfg
    md = (out / "SWEEP.md").read_text()
    assert "opt / near / sub / fail" in md and "env.influence=0.3" in md
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/metrics.csv")}
    again = sweep(["q-oselm"], "paper_fig7", 2, [100, 101], ["env.influence=1.0,0.3"],
                  ["agent.n_hidden=8"], out, jobs=1, progress=False)
    assert again["table"] == doc["table"]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps  # reused, not retrained


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "9-1"], "empty range"),
    (["--grid", "agent.nope=1,2"], "unknown key agent.nope"),
    (["--grid", "env.influence"], "expected SECTION.KEY"),
    (["--algo", "dqn", "--engine", "ray"], "local processes only"),
    (["--scenario", "no_such_arena"], "no_such_arena"),
])
def test_bad_requests_are_one_line_errors(tmp_path, capsys, argv, message):
    out = tmp_path / "sw"
    assert main(["sweep", "--out", str(out), "--episodes", "1", "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not (out / "runs").exists()


def test_dqn_cells_leave_out_the_keys_dqn_ignores(tmp_path):
    """agent.n_hidden means nothing to DQN: a grid over it trains DQN once per seed and
    per value of the keys it reads, not once per cell (the README's example)."""
    from qoselm_mj.experiments.sweep import dqn_note, make_specs, parse_grid

    axes = parse_grid(["env.influence=1.0,0.3", "agent.n_hidden=32,64"])
    specs = make_specs(["q-oselm", "dqn"], "paper_pso14", 30, [100, 101], axes, [], tmp_path,
                       60_000)
    elm = [s for s in specs if s["algo"] == "q-oselm"]
    dqn = [s for s in specs if s["algo"] == "dqn"]
    assert len(elm) == 8 and len(dqn) == 4
    assert sorted({s["cell"] for s in dqn}) == ["env.influence=0.3", "env.influence=1.0"]
    assert len({s["path"] for s in dqn}) == 4
    assert "agent.n_hidden" in dqn_note(["q-oselm", "dqn"], axes)
    assert dqn_note(["q-oselm"], axes) == ""
