"""Rendering: replays of stored episodes, overlays where they belong, videos that decode,
stills, the render CLI's one-line errors, GL back-end failures."""

import os
import re
import subprocess
import sys
from pathlib import Path

# qoselm_mj first: it sets MUJOCO_GL=egl before mujoco is imported.
import qoselm_mj  # noqa: F401  # isort: skip

import mujoco  # noqa: E402
import numpy as np
import pytest
from conftest import make_run

from qoselm_mj.cli import main
from qoselm_mj.media.frame import Overlay, beam_segments
from qoselm_mj.media.replay import RunRenderer
from qoselm_mj.media.video import probe

SMALL = "160x128"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("render") / "run")


@pytest.fixture(scope="module")
def rr(run):
    with RunRenderer(run.path, (640, 480)) as r:
        yield r


def _files(*dirs):
    return {p for d in dirs for p in Path(d).rglob("*")}


def _frames(path):
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    return [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]


def _near(img, colrow, pred, r=2):
    """Does any pixel within r of (col, row) satisfy pred(rgb array)?"""
    c, w = int(round(colrow[0])), int(round(colrow[1]))
    patch = img[max(0, w - r):w + r + 1, max(0, c - r):c + r + 1].reshape(-1, 3).astype(int)
    return bool(np.any(pred(patch)))


def is_red(p):
    return (p[:, 0] > 150) & (p[:, 1] < 110) & (p[:, 2] < 110)


def is_blue(p):
    return (p[:, 2] > 150) & (p[:, 0] < 110)


def _dist_to_polyline(pts, line):
    line = np.asarray(line, float)
    out = np.full(len(pts), np.inf)
    for a, b in zip(line[:-1], line[1:]):
        d = b - a
        t = np.clip(((pts - a) @ d) / max(d @ d, 1e-12), 0, 1)
        out = np.minimum(out, np.hypot(*(pts - (a + t[:, None] * d)).T))
    return out


# ------------------------------------------------------------------------------ geometry

def test_projection_matches_a_rendered_marker(rr):
    """FrameRenderer.project puts a world point where the top camera draws it."""
    fr = rr.renderer
    d = mujoco.MjData(rr.model)
    mujoco.mj_forward(rr.model, d)
    for xy in [(2.5, 7.5), (8.0, 1.5), (8.5, 6.0), (1.5, 2.5)]:  # clear floor
        ov = Overlay(discs=[(xy, 0.25, (1.0, 0.0, 1.0, 1.0))])
        img = fr.render(d, "top", ov).astype(int)
        magenta = (img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] > 180)
        rows, cols = np.nonzero(magenta)
        assert len(rows) > 50
        col, row = fr.project([xy])[0]
        # pixel (i, j) covers [i, i + 1): its centre is i + 0.5
        assert abs(cols.mean() + 0.5 - col) < 0.5 and abs(rows.mean() + 0.5 - row) < 0.5


def test_replay_sets_the_stored_states(rr, run):
    ep = rr.episode(1, "greedy")
    assert ep.steps == len(run.load_episode(1)["greedy_reward"])
    d = mujoco.MjData(rr.model)
    chassis = rr.model.body("robot/chassis").id
    for t in range(0, ep.steps + 1, max(1, ep.steps // 7)):
        d.qpos[:] = ep.qpos[t]
        d.qvel[:] = ep.qvel[t]
        mujoco.mj_forward(rr.model, d)
        assert np.allclose(d.xpos[chassis][:2], ep.pose[t, :2], atol=1e-9)


def test_trail_and_shortest_path_are_drawn_where_they_are(rr):
    """On the last frame, pixels along the route are red and along the planner's path
    blue; without the overlay the same pixels are neither."""
    ep = rr.episode("best", "greedy")
    img = list(rr.frames(ep, text=False))[-1]
    fr = rr.renderer
    sc = rr.scenario
    path = np.asarray(sc.shortest.waypoints)
    trail = ep.pose[:, :2]
    end = trail[-1]
    # Sample points on each polyline, away from the other one, the robot and the markers.
    s = np.linspace(0, 1, 400)
    cum = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    on_path = np.column_stack([np.interp(s * cum[-1], cum, path[:, 0]),
                               np.interp(s * cum[-1], cum, path[:, 1])])
    on_trail = trail[1:-1]
    marks = np.array([sc.start[:2], sc.goal, end])

    def away(p, other, r_other=0.15):
        far = _dist_to_polyline(p, other) > r_other
        for m, rad in zip(marks, (0.3, sc.goal_radius + 0.2, 0.4)):
            far &= np.hypot(*(p - m).T) > rad
        return p[far]

    blue_pts = away(on_path, trail)
    red_pts = away(on_trail, path)
    assert len(blue_pts) > 50 and len(red_pts) > 10, "episode too short for this test"
    d = mujoco.MjData(rr.model)
    d.qpos[:] = ep.qpos[-1]
    mujoco.mj_forward(rr.model, d)
    bare = fr.render(d, "top", Overlay(boxes=rr.base_overlay().boxes))
    blue_px = fr.project(blue_pts)
    red_px = fr.project(red_pts)
    assert np.mean([_near(img, p, is_blue) for p in blue_px]) > 0.95
    assert np.mean([_near(img, p, is_red) for p in red_px]) > 0.95
    assert not any(_near(bare, p, is_blue, 1) for p in blue_px)
    assert not any(_near(bare, p, is_red, 1) for p in red_px)


def test_chase_camera_keeps_the_robot_in_view(rr):
    ep = rr.episode("first", "train")
    fr = rr.renderer
    seen = 0
    for t, img in enumerate(rr.frames(ep, camera="chase", text=False)):
        if t % 10:
            continue
        col, row = fr.project([(*ep.pose[t, :2], 0.05)])[0]
        assert 0.3 * fr.width < col < 0.7 * fr.width
        assert 0.4 * fr.height < row < fr.height
        assert img.std() > 10
        seen += 1
    assert seen >= 2


def test_beams_end_at_the_readings(rr):
    ep = rr.episode(1, "train")
    d = mujoco.MjData(rr.model)
    d.qpos[:] = ep.qpos[0]
    mujoco.mj_forward(rr.model, d)
    beams = beam_segments(rr.model, d)
    assert len(beams) == rr.cfg["env"]["n_beams"]
    rf = rr.model.sensor_type == mujoco.mjtSensor.mjSENS_RANGEFINDER
    ranges = d.sensordata[rr.model.sensor_adr[rf]]
    for (a, b, rgba), r in zip(beams, ranges):
        length = np.linalg.norm(b - a)
        assert abs(length - (r if r >= 0 else rr.cfg["env"]["cutoff"])) < 1e-9
        assert abs(a[2] - b[2]) < 1e-9  # horizontal


def test_episode_selection(rr, run):
    rows = run.read_metrics()
    ok = [r for r in rows if r["greedy_success"]]
    if ok:
        want = min(ok, key=lambda r: (r["greedy_path_length"], r["episode"]))["episode"]
    else:
        want = min(rows, key=lambda r: (-r["greedy_return"], r["episode"]))["episode"]
    assert rr.resolve("best", "greedy") == (want, "greedy")
    assert rr.resolve("first") == (1, "greedy")
    assert rr.resolve("last") == (len(rows), "greedy")
    assert rr.resolve(2, "train") == (2, "train")


def test_greedy_rollout_of_the_checkpoint_is_the_last_greedy_episode(rr, run):
    """The agent saved after the last episode is the one its greedy evaluation used."""
    ep = rr.rollout()
    last = run.load_episode(len(run.read_metrics()))
    assert np.allclose(ep.qpos, last["greedy_qpos"])
    assert ep.outcome == str(last["greedy_outcome"])


# ------------------------------------------------------------------------------ outputs

def test_video_decodes_to_the_expected_non_blank_frames(run, tmp_path, capsys):
    out = tmp_path / "ep1.mp4"
    assert main(["render", str(run.path), "--episode", "1", "--size", "320x240",
                 "--hold", "0.5", "--beams", "-o", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    steps = len(run.load_episode(1)["greedy_reward"])
    info = probe(out)
    assert info["codec"].startswith("h264") and info["pix_fmt"].startswith("yuv420p")
    fps = 1.0 / run.load_config()["env"]["control_timestep"]  # real time
    assert info["size"] == (320, 240) and info["fps"] == pytest.approx(fps)
    frames = _frames(out)
    assert len(frames) == steps + 1 + round(0.5 * fps) == info["frames"]
    assert all(f.std() > 10 for f in frames)
    assert np.abs(frames[0].astype(int) - frames[steps].astype(int)).mean() > 0.5
    assert not list(tmp_path.glob(".*part*"))


def test_gif_and_default_names(run, capsys):
    import imageio.v3 as iio

    assert main(["render", str(run.path), "--episode", "first", "--kind", "train", "--gif",
                 "--size", SMALL, "--hold", "0", "--fps", "20"]) == 0
    gif = run.path / "video_first_train.gif"
    frames = iio.imread(gif, index=None)
    steps = len(run.load_episode(1)["train_reward"])
    assert frames.shape[0] == steps + 1 and frames.shape[1:3] == (128, 160)
    assert main(["render", str(run.path), "--episode", "greedy", "--camera", "chase",
                 "--size", SMALL, "--hold", "0"]) == 0
    assert probe(run.path / "video_greedy.mp4")["frames"] > 1
    capsys.readouterr()


def test_still_shows_the_paths(run, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "paths.png"
    assert main(["render", str(run.path), "--still", "-o", str(out)]) == 0
    img = iio.imread(out)
    assert img.shape == (480, 640, 3)
    flat = img.reshape(-1, 3).astype(int)
    assert is_red(flat).sum() > 100 and is_blue(flat).sum() > 100
    # The earliest path is drawn faint (pink): lighter than the last one's pure red.
    pink = (flat[:, 0] > 200) & (flat[:, 1] > 110) & (flat[:, 1] < 200) & (flat[:, 2] < 200)
    assert pink.sum() > 20


def test_a_failure_while_encoding_leaves_nothing(run, tmp_path, monkeypatch):
    real = RunRenderer.frames

    def broken(self, *a, **k):
        for i, f in enumerate(real(self, *a, **k)):
            if i == 3:
                raise RuntimeError("boom")
            yield f

    monkeypatch.setattr(RunRenderer, "frames", broken)
    with pytest.raises(RuntimeError):
        main(["render", str(run.path), "--size", SMALL, "-o", str(tmp_path / "x.mp4")])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,words", [
    (["{missing}"], "no such run directory"),
    (["{empty}"], "not a run directory"),
    (["{run}", "--episode", "99"], "out of range"),
    (["{run}", "--episode", "bestest"], "--episode"),
    (["{run}", "--episode", "0"], "--episode"),
    (["{run}", "--camera", "side"], "--camera"),
    (["{run}", "--size", "641x480"], "--size"),
    (["{run}", "--fps", "0"], "--fps"),
    (["{run}", "-o", "/nonexistent/dir/x.mp4"], "does not exist"),
    (["{run}", "-o", "{tmp}/x.avi"], ".mp4"),
    (["{run}", "--gif", "-o", "{tmp}/x.mp4"], ".gif"),
    (["{run}", "--still", "-o", "{tmp}/x.mp4"], ".png"),
    (["{run}", "--still", "--episode", "3"], "--still"),
    (["{run}", "--episode", "greedy", "--kind", "train"], "greedy"),
    (["{nodata}"], "no stored episodes"),
])
def test_render_bad_inputs_exit_2_with_one_line_and_write_nothing(run, tmp_path, capsys,
                                                                  args, words):
    (tmp_path / "empty").mkdir()
    nodata = tmp_path / "nodata"
    nodata.mkdir()
    (nodata / "config.toml").write_text((run.path / "config.toml").read_text())
    (nodata / "metrics.csv").write_text((run.path / "metrics.csv").read_text())
    subs = {"missing": str(tmp_path / "nope"), "empty": str(tmp_path / "empty"),
            "run": str(run.path), "tmp": str(tmp_path), "nodata": str(nodata)}
    before = _files(tmp_path, run.path)
    rc = main(["render"] + [a.format(**subs) for a in args])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.match(r"qoselm-mj( render)?: error: ", lines[0])
    assert words in lines[0]
    assert _files(tmp_path, run.path) == before


# ------------------------------------------------------------------------------ GL back ends

def _cli(args, env_changes, cwd):
    # A user's shell: no display, and no PYOPENGL_PLATFORM (qoselm_mj set it in this
    # process when it chose egl; it would carry over and hide a MUJOCO_GL problem).
    drop = ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_changes)
    return subprocess.run([sys.executable, "-m", "qoselm_mj.cli"] + args, env=env,
                          cwd=cwd, capture_output=True, text=True, timeout=120)


def test_no_egl_display_is_one_line_naming_the_backend(run, tmp_path):
    """A machine whose EGL has no usable driver (simulated: no vendor library)."""
    out = tmp_path / "x.mp4"
    p = _cli(["render", str(run.path), "-o", str(out)],
             {"MUJOCO_GL": "egl", "__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent.json"},
             tmp_path)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "MUJOCO_GL=egl" in lines[0], p.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_glfw_without_a_display_is_a_one_line_error(tmp_path):
    out = tmp_path / "x.png"
    p = _cli(["scenario", "preview", "paper_fig7", "-o", str(out)], {"MUJOCO_GL": "glfw"},
             tmp_path)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    # glfw's own warnings (no DISPLAY) are folded into the one line
    assert len(lines) == 1 and "MUJOCO_GL=glfw" in lines[0] and "DISPLAY" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("backend", ["osmesa", "bogus"])
def test_unusable_backend_at_import_is_one_line(tmp_path, backend):
    p = _cli(["scenario", "preview", "paper_fig7", "-o", str(tmp_path / "x.png")],
             {"MUJOCO_GL": backend}, tmp_path)
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and f"MUJOCO_GL={backend}" in lines[0]


def test_bench_render_smoke():
    from qoselm_mj.experiments.bench import bench_render

    res = bench_render(frames=12, sizes=((160, 128),), repeats=1)
    r = res["160x128"]
    assert r["render_fps"] > 0 and r["render_encode_fps"] > 0 and r["encode_only_fps"] > 0
    assert res["target_end_to_end_fps_640x480"] == 50.0
