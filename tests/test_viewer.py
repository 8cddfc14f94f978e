"""MuJoCo's own tools: `scenario export` (one MJCF file plain MuJoCo loads) and `view`
(mujoco.viewer; screenshots under Xvfb, skipped where Xvfb is not installed)."""

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import make_run

from qoselm_mj.cli import main
from qoselm_mj.world.scenario import load_scenario
from qoselm_mj.world.task import build_model

XVFB = "/usr/bin/Xvfb"


# ------------------------------------------------------------------------------ export

def test_export_loads_in_plain_mujoco_and_simulates_like_the_task(tmp_path, capsys):
    out = tmp_path / "fig7_robot.xml"
    assert main(["scenario", "export", "paper_fig7", "-o", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    text = out.read_text()
    assert "<include" not in text and "robot.xml" not in text and "paper_fig7.xml" not in text
    m1 = mujoco.MjModel.from_xml_path(str(out))
    m0 = build_model(load_scenario("paper_fig7"))
    for k in ("nq", "nv", "nu", "nbody", "ngeom", "nsensor", "ncam", "nsite"):
        assert getattr(m1, k) == getattr(m0, k), k
    assert [m1.geom(i).name for i in range(m1.ngeom)] == [m0.geom(i).name for i in range(m0.ngeom)]
    assert np.allclose(m1.geom_size, m0.geom_size, atol=1e-6)
    assert m1.opt.timestep == m0.opt.timestep and m1.opt.integrator == m0.opt.integrator
    assert np.allclose(m1.stat.center, [5, 5, 0]) and m1.vis.global_.elevation == -60
    d0, d1 = mujoco.MjData(m0), mujoco.MjData(m1)
    for m, d in ((m0, d0), (m1, d1)):
        for i in range(400):
            d.ctrl[:] = [10.0, 7.0] if i < 200 else [6.0, 12.0]
            mujoco.mj_step(m, d)
    assert np.allclose(d1.qpos, d0.qpos, atol=1e-4) and np.abs(d0.qpos[:2] - d0.qpos[:2]).max() == 0
    assert np.allclose(d1.sensordata, d0.sensordata, atol=1e-3)
    assert np.hypot(*(d1.qpos[:2] - m1.body("robot/chassis").pos[:2])) > 0.5  # it drove


def test_export_options_and_refusals(tmp_path, capsys):
    out = tmp_path / "e.xml"
    assert main(["scenario", "export", "paper_pso10", "-o", str(out), "--n-beams", "8"]) == 0
    assert mujoco.MjModel.from_xml_path(str(out)).nsensor == 8
    before = out.read_bytes()
    for args, words in ((["paper_fig7", "-o", str(out)], "already exists"),
                        (["nope", "-o", str(tmp_path / "n.xml")], "nope"),
                        (["paper_fig7", "-o", str(tmp_path / "n.txt")], ".xml")):
        capsys.readouterr()
        assert main(["scenario", "export", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0] and err[0].startswith("qoselm-mj")
    assert out.read_bytes() == before and not (tmp_path / "n.xml").exists()


# ------------------------------------------------------------------------------ view: errors

def test_view_without_a_display_is_one_line(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", "paper_fig7"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "DISPLAY" in err[0] and "xvfb-run" in err[0]


def test_view_bad_requests(tmp_path, capsys):
    for args, words in (([], "SCENARIO"), (["paper_fig7", "--seconds", "3"], "--run"),
                        (["--run", str(tmp_path / "nope")], "no such run directory")):
        assert main(["view", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err


# ------------------------------------------------------------------------------ view: Xvfb

def _read_xwd(path: Path) -> np.ndarray:
    """The RGB image of an XWD file (Xvfb -fbdir keeps the screen in one)."""
    b = path.read_bytes()
    h = struct.unpack(">25I", b[:100])
    header, width, height, byte_order, bpp, bpl, ncolors = h[0], h[4], h[5], h[7], h[11], h[12], h[19]
    px = np.frombuffer(b, np.uint8, count=bpl * height, offset=header + 12 * ncolors)
    px = px.reshape(height, bpl)[:, :width * bpp // 8].reshape(height, width, bpp // 8)
    return px[..., [2, 1, 0]] if byte_order == 0 else px[..., [1, 2, 3]]


@pytest.fixture
def xvfb(tmp_path):
    if not os.path.exists(XVFB):
        pytest.skip("needs Xvfb (apt-get install -y xvfb)")
    fb = tmp_path / "fb"
    fb.mkdir()
    for n in range(90, 140):
        if not os.path.exists(f"/tmp/.X11-unix/X{n}") and not os.path.exists(f"/tmp/.X{n}-lock"):
            break
    p = subprocess.Popen([XVFB, f":{n}", "-screen", "0", "1280x800x24", "-fbdir", str(fb),
                          "-nolisten", "tcp"], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while not os.path.exists(f"/tmp/.X11-unix/X{n}") and time.monotonic() < deadline:
        time.sleep(0.1)
    try:
        yield f":{n}", fb / "Xvfb_screen0"
    finally:
        p.terminate()
        p.wait(timeout=20)


def _light(img):
    """Pixels of the light floor (the arena seen by the viewer, not its dark panels)."""
    return int((img.reshape(-1, 3).min(axis=1) > 200).sum())


def _red(img):
    f = img.reshape(-1, 3).astype(int)
    return int(((f[:, 0] > 170) & (f[:, 1] < 110) & (f[:, 2] < 110)).sum())


def _shot_when(screen: Path, proc, drawn, timeout=90.0) -> np.ndarray:
    """The first screenshot for which drawn(img) holds (the viewer takes a few seconds
    to show the scene: "LOADING..." first), or the last one taken."""
    deadline = time.monotonic() + timeout
    img = _read_xwd(screen)
    while time.monotonic() < deadline and proc.poll() is None:
        img = _read_xwd(screen)
        if drawn(img):
            return img
        time.sleep(0.5)
    return img


def test_view_with_a_run_shows_the_agent_driving(xvfb, tmp_path):
    display, screen = xvfb
    run = make_run(tmp_path / "run", episodes=2)
    env = dict(os.environ, DISPLAY=display)
    p = subprocess.Popen([sys.executable, "-m", "qoselm_mj", "view", "--run", str(run.path),
                          "--seconds", "25", "--speed", "4"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        img = _shot_when(screen, p, lambda im: _light(im) > 5000)
        out, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-2000:]
    assert img.std() > 20 and _light(img) > 5000, "blank screen"
    colours = np.unique(img.reshape(-1, 3) // 8, axis=0)
    assert len(colours) > 40  # floor, walls, the robot, the paths: not a flat fill
    lines = [ln for ln in out.splitlines() if ln.startswith("episode ")]
    assert lines and all(" steps, return " in ln for ln in lines[:-1]), out
    # the episode --seconds cut short says so (a line, not silence)
    assert " steps, return " in lines[-1] or "stopped unfinished (--seconds reached)" in \
        lines[-1], out


def test_view_seconds_shorter_than_an_episode_says_it_stopped(xvfb, tmp_path):
    display, _ = xvfb
    run = make_run(tmp_path / "run", episodes=2)
    env = dict(os.environ, DISPLAY=display)
    p = subprocess.run([sys.executable, "-m", "qoselm_mj", "view", "--run", str(run.path),
                        "--seconds", "8"], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    assert "stopped unfinished (--seconds reached)" in last, p.stdout


def test_view_of_a_scenario_opens_the_interactive_viewer(xvfb):
    display, screen = xvfb
    env = dict(os.environ, DISPLAY=display)
    p = subprocess.Popen([sys.executable, "-m", "qoselm_mj", "view", "paper_fig7"], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        img = _shot_when(screen, p, lambda im: _red(im) > 500 or _light(im) > 5000)
        assert p.poll() is None, p.stderr.read()[-2000:]  # running until its window closes
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
    # The light floor, and mostly also the scenario's red boxes (MuJoCo's viewer under
    # Xvfb, with no window manager, sometimes draws only a corner of its picture).
    assert img.std() > 20 and (_red(img) > 500 or _light(img) > 5000)
