"""The HTML report: self-contained (data: URIs), with the curves, the still and a video
that decodes; several runs compare; one-line errors; and it opens in a real browser."""

import base64
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import make_run

import qoselm_mj  # noqa: F401  (first: sets MUJOCO_GL=egl before mujoco is imported)
from qoselm_mj.cli import main
from qoselm_mj.media.report import write_report
from qoselm_mj.media.video import probe

CHROMIUM = "/usr/bin/chromium"
SIZE = (320, 240)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    return [make_run(base / "a", seed=0), make_run(base / "b", episodes=4, seed=1)]


@pytest.fixture(scope="module")
def report(runs):
    """One run's report at its default place (renders RUN/video_best.mp4)."""
    res = write_report([runs[0].path], size=SIZE)
    return Path(res["path"]), res


def _data(html, mime):
    return [base64.b64decode(m) for m in re.findall(rf'src="data:{mime};base64,([^"]+)"', html)]


def test_one_run_report_is_self_contained(report, runs):
    import imageio.v3 as iio

    path, res = report
    assert path == runs[0].path / "report.html" and res["videos"] == ["embedded"]
    html = path.read_text()
    assert html.startswith("<!DOCTYPE html>") and html.rstrip().endswith("</html>")
    assert not re.search(r'(src|href)="(?!data:)', html), "external reference in the page"
    assert 'class="summary"' in html and 'class="config"' in html
    for key in ("converged at (episode)", "greedy success rate", "path error at convergence",
                "final greedy path error", "wall time"):
        assert key in html
    pngs = _data(html, "image/png")
    assert len(pngs) == 2 and 'data-role="curves"' in html and 'data-role="still"' in html
    curves, still = (iio.imread(p) for p in pngs)
    assert curves.shape[0] > 400 and curves.std() > 10
    assert still.shape[:2] == (SIZE[1], SIZE[0]) and still.std() > 10
    vids = _data(html, "video/mp4")
    assert len(vids) == 1 and vids[0] == (runs[0].path / "video_best.mp4").read_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "v.mp4"
        f.write_bytes(vids[0])
        info = probe(f)
    assert info["codec"].startswith("h264") and info["pix_fmt"].startswith("yuv420p")
    assert info["frames"] > 1 and info["size"] == SIZE


def test_an_existing_video_is_reused(report, runs, tmp_path):
    vid = runs[0].path / "video_best.mp4"
    mtime = vid.stat().st_mtime_ns
    res = write_report([runs[0].path], tmp_path / "again.html", size=SIZE)
    assert vid.stat().st_mtime_ns == mtime
    assert _data(Path(res["path"]).read_text(), "video/mp4")[0] == vid.read_bytes()


def test_a_big_video_goes_beside_the_page(report, runs, tmp_path):
    out = tmp_path / "r.html"
    res = write_report([runs[0].path], out, size=SIZE, embed_limit_mb=0.0)
    assert res["videos"] == ["beside"]
    beside = tmp_path / f"r_{runs[0].path.name}.mp4"
    assert beside.read_bytes() == (runs[0].path / "video_best.mp4").read_bytes()
    html = out.read_text()
    assert f'src="{beside.name}"' in html and "data:video/mp4" not in html


def test_several_runs_compare(runs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["report", str(runs[0].path), str(runs[1].path), "--no-video",
                 "--size", "320x240"]) == 0
    assert "wrote report.html" in capsys.readouterr().out
    html = (tmp_path / "report.html").read_text()
    table = re.search(r'<table class="comparison">(.*?)</table>', html, re.S).group(1)
    assert table.count("<tr>") == 3  # header + 2 runs
    assert ">a<" in table and ">b<" in table
    assert 'data-role="curves-overlay"' in html
    assert html.count('<section class="run"') == 2 and "<video" not in html
    assert len(_data(html, "image/png")) == 1 + 2 * 2  # overlay + (curves, still) per run


@pytest.mark.parametrize("args,words", [
    (["{tmp}/nope"], "no such run directory"),
    (["{run}", "-o", "{tmp}/r.txt"], ".html"),
    (["{run}", "-o", "/nonexistent/dir/r.html"], "does not exist"),
    (["{run}", "--size", "100x100"], "--size"),
    (["{run}", "--embed-limit", "-1"], "--embed-limit"),
])
def test_report_bad_inputs_exit_2_with_one_line(runs, tmp_path, capsys, args, words):
    subs = {"tmp": str(tmp_path), "run": str(runs[1].path)}
    before = set(runs[1].path.rglob("*")) | set(tmp_path.rglob("*"))
    rc = main(["report"] + [a.format(**subs) for a in args])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and re.match(r"qoselm-mj( report)?: error: ", lines[0])
    assert words in lines[0]
    assert set(runs[1].path.rglob("*")) | set(tmp_path.rglob("*")) == before


# ------------------------------------------------------------------------------ browser

def _chromium(args, tmp, timeout=90):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={tmp}/profile", "--hide-scrollbars"] + args
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, HOME=str(tmp)))


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs /usr/bin/chromium "
                    "(apt-get install -y chromium)")
def test_browser_opens_the_report_and_plays_the_video(report, tmp_path):
    """Headless Chromium: the DOM has the images, the tables and a <video> whose H.264
    the browser decoded (the page's script marks it data-state=loaded with its size);
    a screenshot is not blank."""
    import imageio.v3 as iio

    path, _ = report
    url = path.resolve().as_uri()
    p = _chromium(["--virtual-time-budget=10000", "--dump-dom", url], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    dom = p.stdout
    assert len(re.findall(r"<img\b", dom)) == 2
    assert len(re.findall(r"<table\b", dom)) >= 2
    video = re.search(r"<video\b[^>]*>", dom).group(0)
    assert 'data-state="loaded"' in video, video[:300]
    assert f'data-video-width="{SIZE[0]}"' in video and f'data-video-height="{SIZE[1]}"' in video
    assert float(re.search(r'data-duration="([\d.]+)"', video).group(1)) > 0.1

    shot = tmp_path / "shot.png"
    p = _chromium(["--virtual-time-budget=10000", "--window-size=1200,1800",
                   f"--screenshot={shot}", url], tmp_path)
    assert p.returncode == 0 and shot.is_file(), p.stderr[-2000:]
    img = iio.imread(shot)[..., :3]
    assert img.shape[:2] == (1800, 1200)
    assert img.std() > 20  # not a blank page
    colours = np.unique(img.reshape(-1, 3) // 16, axis=0)
    assert len(colours) > 50  # text, plots and the arena, not a flat fill
    # The still's red and blue paths are on screen.
    flat = img.reshape(-1, 3).astype(int)
    assert ((flat[:, 0] > 150) & (flat[:, 1] < 110) & (flat[:, 2] < 110)).sum() > 30
    assert ((flat[:, 2] > 150) & (flat[:, 0] < 110)).sum() > 30
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)


# ------------------------------------------------------------------------------ comparisons

def test_runs_of_one_configuration_are_grouped_with_medians(runs, tmp_path, monkeypatch):
    from qoselm_mj.config import resolve
    from qoselm_mj.media import curves as C
    from qoselm_mj.media import report as R
    from qoselm_mj.training.train import train

    other = train(resolve("td", None, ["env.time_limit=8.0", "agent.gamma=0.9"],
                          scenario="paper_fig7", episodes=3, seed=0), tmp_path / "g09",
                  quiet=True)
    loaded = [R._Run(p) for p in (runs[0].path, runs[1].path, other.path)]
    groups = C.config_groups(loaded)
    assert [(label, [r.name for r in rs]) for label, rs in groups] == [
        ("td paper_fig7 gamma=0.95", ["a", "b"]), ("td paper_fig7 gamma=0.9", ["g09"])]
    bands = []
    monkeypatch.setattr(C, "_band", lambda ax, x, ys, color, label: bands.append((x, ys)))
    C.curves_png(loaded)
    assert len(bands) == 2 * len(C.PANELS)  # one group of two: every panel, both axes
    x, ys = bands[len(C.PANELS)]  # greedy return against env steps: one row per run
    assert ys.shape == (2, len(x)) and x[-1] == max(loaded[0].env_steps[-1],
                                                    loaded[1].env_steps[-1])
    monkeypatch.undo()
    res = write_report([r.run.path for r in loaded], tmp_path / "c.html", video=False)
    html = Path(res["path"]).read_text()
    g = re.search(r'<table class="comparison groups">(.*?)</table>', html, re.S).group(1)
    assert g.count("<tr>") == 2 and "td paper_fig7 gamma=0.95" in g
    steps = sum(r["steps"] for r in loaded[0].rows)
    assert loaded[0].summary["env_steps"] == steps == loaded[0].env_steps[-1]


def test_grid_is_the_last_finished_episode():
    from qoselm_mj.media.curves import _on_grid

    x = np.array([10.0, 25.0, 40.0])
    y = np.array([1.0, 2.0, 3.0])
    got = _on_grid(x, y, np.array([0.0, 10.0, 24.0, 25.0, 40.0, 41.0]))
    assert np.array_equal(got[1:5], [1.0, 1.0, 2.0, 3.0])
    assert np.isnan(got[0]) and np.isnan(got[5])


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="needs /usr/bin/chromium "
                    "(apt-get install -y chromium)")
def test_comparison_table_fits_a_1280_px_page(runs, tmp_path):
    paths = []
    for i in range(8):  # long run names, as reproduce writes them
        p = tmp_path / f"table1_qoselm_paper_fig7_seed_{i:02d}_with_a_long_name"
        shutil.copytree(runs[i % 2].path, p)
        paths.append(p)
    out = tmp_path / "wide.html"
    write_report(paths, out, video=False, size=SIZE)
    p = _chromium(["--virtual-time-budget=10000", "--window-size=1280,900", "--dump-dom",
                   out.resolve().as_uri()], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    width = int(re.search(r'<html[^>]*data-scroll-width="(\d+)"', p.stdout).group(1))
    rights = [int(v) for v in re.findall(r'<table class="comparison[^"]*"[^>]*data-right="(\d+)"',
                                         p.stdout)]
    assert width <= 1280 and len(rights) == 2 and max(rights) <= 1280, (width, rights)
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)
