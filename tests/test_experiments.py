"""`qoselm-mj reproduce --quick`: every experiment runs, writes results.json and REPORT.md,
and a second call reuses the finished runs and gives the same numbers."""

import json
import os

import pytest

from qoselm_mj.cli import main
from qoselm_mj.experiments.reproduce import reproduce
from qoselm_mj.experiments.stats import classify
from qoselm_mj.training.rundir import RunDir


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    res = reproduce("all", out, runs=1, jobs=2, quick=True, progress=False)
    return out, res


def test_all_experiments_write_results_and_report(quick):
    out, res = quick
    assert set(res) == {"table1", "pso10", "pso14", "adapt", "fig13", "heldout", "hand", "dqn"}
    doc = json.loads((out / "results.json").read_text())
    assert "converged_at" in doc["definitions"] and doc["paper"]["table1"]["td"]["iterations"] == 100
    t1 = doc["experiments"]["table1"]
    for algo in ("td", "q-oselm"):
        g = t1[algo]
        assert g["runs"] == 1 and g["converged"] + g["failures"] == 1
        run = g["per_run"][0]["run"]
        assert (out / "runs").is_dir() and run.startswith(str(out))
    f13 = doc["experiments"]["fig13"]
    assert len(f13["q-oselm"]) == f13["episodes"] and all(0 <= v <= 1 for v in f13["q-oselm"])
    ad = doc["experiments"]["adapt"]
    assert len(ad["curve"]) == doc["settings"]["adapt_episodes"]
    ho = doc["experiments"]["heldout"]
    assert set(ho["algos"]) == {"q-oselm", "pso-elm", "td"}
    assert all(len(r["outcomes"]) == ho["eval_arenas"] for rows in ho["algos"].values() for r in rows)
    assert all(len(r["hand_outcomes"]) == len(ho["hand_arenas"])
               for rows in ho["algos"].values() for r in rows)
    hand = doc["experiments"]["hand"]
    assert set(hand["table"]) == {"paper", "geodesic"}
    for algos in hand["table"].values():
        assert set(algos) == {"q-oselm", "pso-elm"}
        for t in algos.values():
            assert set(t["per_arena"]) == set(hand["arenas"])
    assert len(f13["training_precision"]["q-oselm"]) == f13["episodes"]
    md = (out / "REPORT.md").read_text()
    for heading in ("Table 1", "phase 1", "phase 2", "changing the arena", "Fig. 13",
                    "unseen arenas", "hand-made arenas learned from scratch", "DQN"):
        assert heading in md
    assert "| TD | 100 |" in md and "| Q-OSELM | 25 |" in md
    assert (out / "plots" / "fig13_accuracy.png").is_file()
    # What each experiment cost, from its runs' records: table1 is 2 runs (TD, Q-OSELM),
    # hand 2 arenas x 2 rewards x 2 learners; the decisions are those of the metrics.
    cost = doc["cost"]
    assert set(cost) == set(res) and cost["table1"]["runs"] == 2 and cost["hand"]["runs"] == 8
    steps = sum(r["steps"] + (r["greedy_steps"] or 0)
                for p in (out / "runs").glob("table1_*") for r in RunDir(p).read_metrics())
    assert cost["table1"]["decisions"] == steps > 0 and cost["table1"]["run_s"] > 0
    assert all(c["elapsed_s_this_call"] >= 0 for c in cost.values())
    assert doc["cpu_s_this_call"] > 0 and "## What each experiment costs" in md


def _files(runs):
    return sorted(p for p in runs.glob("table1_*/**/*") if p.is_file() and p.name != ".lock")


def test_second_call_reuses_runs_and_matches(quick):
    out, res = quick
    # Every file of the first call's table1 runs gets a time no write can give it (1 ns
    # after the epoch), so a file written again shows whatever the clock and the speed.
    written = _files(out / "runs")
    assert any(p.name == "metrics.csv" for p in written)
    for p in written:
        os.utime(p, ns=(1, 1))
    again = reproduce("table1", out, runs=1, jobs=1, quick=True, progress=False)
    # Reused, not retrained: no file of the first call's runs written again, none added.
    assert _files(out / "runs") == written
    assert [p for p in written if p.stat().st_mtime_ns != 1] == []
    for algo in ("td", "q-oselm"):
        a, b = res["table1"][algo], again["table1"][algo]
        assert a["per_run"] == b["per_run"]


def test_classification():
    assert classify(None) == "failure"
    assert classify(0.05) == "optimal"
    assert classify(0.051) == "near_optimal"
    assert classify(0.2) == "near_optimal"
    assert classify(0.21) == "sub_optimal"


def test_cli_errors(tmp_path, capsys):
    assert main(["reproduce", "nope"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["reproduce", "table1", "--runs", "0"]) == 2
    assert main(["reproduce", "table1", "--out", str(tmp_path / "f" / "x"), "--runs", "1",
                 "--quick", "--quiet", "--jobs", "1"]) == 0


CHROMIUM = "/usr/bin/chromium"
SHOTS = os.environ.get("QOSELM_MJ_SHOTS")  # a folder: keep the screenshots there


def test_report_html_is_the_report_as_a_page(quick):
    """REPORT.html beside REPORT.md: the same headings and tables, the plots and a still of
    one run per experiment embedded (data: URIs, nothing outside the file)."""
    import re

    out, res = quick
    md = (out / "REPORT.md").read_text()
    page = (out / "REPORT.html").read_text()
    assert page.count('<table class="repro">') == md.count("\n| --- ")
    assert page.count("<h2>") == md.count("\n## ")
    plots = re.findall(r'data-role="plot"[^>]*src="data:image/png;base64,', page)
    assert len(plots) == md.count("](plots/")
    stills = re.findall(r'<figure class="still"><img data-role="still" alt="([^"]+)" '
                        r'src="data:image/png;base64,', page)
    with_runs = ("table1", "pso10", "pso14", "adapt", "fig13", "heldout", "hand")
    assert len(stills) >= len(with_runs) and any("table1_qoselm_s0" in s for s in stills), stills
    assert 'src="http' not in page and "src=\"plots/" not in page
    for key in with_runs:
        assert (out / "plots" / f"still_{key}.png").is_file(), key


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs /usr/bin/chromium "
                    "(apt-get install -y chromium)")
def test_report_html_in_a_browser_fits_1280_px(quick, tmp_path):
    """Headless Chromium at 1280 px: no horizontal scrolling, every table's right edge on
    the page, every image decoded and no wider than the page; a screenshot not blank."""
    import re
    import shutil
    import subprocess

    import imageio.v3 as iio
    import numpy as np

    out, _ = quick
    url = (out / "REPORT.html").resolve().as_uri()

    def chromium(args):
        cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--hide-scrollbars",
               f"--user-data-dir={tmp_path}/profile", "--virtual-time-budget=10000"] + args
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                              env=dict(os.environ, HOME=str(tmp_path)))

    p = chromium(["--window-size=1280,900", "--dump-dom", url])
    assert p.returncode == 0, p.stderr[-2000:]
    dom = p.stdout
    width = int(re.search(r'<html[^>]*data-scroll-width="(\d+)"', dom).group(1))
    rights = [int(v) for v in re.findall(r'<table class="repro"[^>]*data-right="(\d+)"', dom)]
    assert width <= 1280 and rights and max(rights) <= 1280, (width, rights)
    shot = tmp_path / "report_html.png"
    p = chromium(["--window-size=1280,2400", f"--screenshot={shot}", url])
    assert p.returncode == 0 and shot.is_file(), p.stderr[-2000:]
    img = iio.imread(shot)[..., :3]
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3) // 16, axis=0)) > 50
    if SHOTS:
        os.makedirs(SHOTS, exist_ok=True)
        shutil.copy(shot, os.path.join(SHOTS, "reproduce_report_html.png"))
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)


def test_report_html_reads_report_md_markdown(tmp_path):
    """The reader of REPORT.md's Markdown: headings, lists, tables, code, images only from
    OUT/plots (a path outside is not embedded), text escaped."""
    from qoselm_mj.experiments.report_html import markdown_to_html

    (tmp_path / "plots").mkdir()
    (tmp_path / "plots" / "a.png").write_bytes(b"\x89PNG\r\n\x1a\nfake")
    (tmp_path / "secret.png").write_bytes(b"\x89PNG\r\n\x1a\nsecret")
    md = "\n".join([
        "# Title", "", "Some `code` and **bold** <b>not a tag</b>.", "",
        "## Table 1: x", "", "| a | b |", "| --- | --- |", "| 1 | 2 % |", "",
        "![a plot](plots/a.png)", "", "![escape](../secret.png)", "![up](secret.png)", "",
        "* **k**: one", "  continued", "* two", "", "```", "x = 1 < 2", "```"])
    page = markdown_to_html(md, tmp_path, {"table1": "<figure>STILL</figure>"})
    assert "<h1>Title</h1>" in page and "<code>code</code>" in page
    assert "<strong>bold</strong>" in page and "&lt;b&gt;not a tag&lt;/b&gt;" in page
    assert page.count("<tr>") == 2 and "<td>2 %</td>" in page
    assert page.count("data:image/png;base64,") == 1  # only the plot under OUT/plots
    assert "(plot secret.png missing)" in page and "(plot ../secret.png missing)" in page
    assert "<li><strong>k</strong>: one continued</li>" in page
    assert "<pre>x = 1 &lt; 2</pre>" in page
    assert page.index("STILL") > page.index("<table")  # at the end of its section


def test_reproduce_learners_is_opt_in_and_reports_the_new_learner(tmp_path):
    """`reproduce learners` (not part of `all`): the new learner beside Q-OSELM on the same
    seeds, in results.json and REPORT.md."""
    from qoselm_mj.experiments.beyond_paper import (LEARNERS_HAND_FACTOR, NEW_LEARNERS,
                                                    learners_hand_seeds)
    from qoselm_mj.experiments.reproduce import settings
    from qoselm_mj.experiments.reproduce import EXPERIMENTS, EXTRA_EXPERIMENTS

    assert "learners" in EXTRA_EXPERIMENTS and "learners" not in EXPERIMENTS
    st_sets = dict(runs=1, jobs=2, quick=True, progress=False)
    res = reproduce("learners", tmp_path, **st_sets)["learners"]
    algos = ["q-oselm", *NEW_LEARNERS]
    assert res["algos"] == algos and "q-oselm-ensemble" in NEW_LEARNERS
    assert set(res["pso14"]["table"]) == {"paper", "influence 0.3"}
    for part in ("table1", "pso14"):
        for algos_t in res[part]["table"].values():
            assert sorted(algos_t) == sorted(algos)
            assert all(g["runs"] == 1 for g in algos_t.values())
    hand = res["hand"]
    assert hand["seeds"] == 1 and set(hand["table"]) == {"paper", "geodesic"}
    assert learners_hand_seeds(settings(False, None)) == 3 * LEARNERS_HAND_FACTOR == 12
    for t in hand["table"]["geodesic"].values():
        assert set(t["per_arena"]) == set(hand["arenas"])
        assert all(g["runs"] == hand["seeds"] for g in t["per_arena"].values())
        assert 0 <= t["converged_share"] <= t["succeeded_share"] <= 1
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert "learners_pso14_influence_0.3_q-oselm-ensemble_s0" in runs
    ens = RunDir(tmp_path / "runs" / "learners_pso14_influence_0.3_q-oselm-ensemble_s0"
                 ).load_config()
    assert ens["env"]["influence"] == 0.3
    assert ens["agent"]["greedy_average"] == 0.8  # its named setting (NEW_LEARNER_SETTINGS)
    assert RunDir(tmp_path / "runs" / "learners_pso14_influence_0.3_q-oselm_s0"
                  ).load_config()["agent"]["greedy_average"] == 0.0  # the paper's Q-OSELM
    assert res["settings"] == {"q-oselm-ensemble": ["agent.greedy_average=0.8"]}
    md = (tmp_path / "REPORT.md").read_text()
    assert "## Beyond the paper: the new learners beside Q-OSELM" in md
    assert "q-oselm-ensemble with agent.greedy_average=0.8" in md
    assert "| paper_pso14 (1 seeds, 8 episodes) | influence 0.3 | q-oselm-ensemble |" in md
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["cost"]["learners"]["runs"] == len(runs)
