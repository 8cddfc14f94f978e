"""Pictures people read: the robot's heading in the top view, beams with contrast on the
floor, obstacles one colour in previews and replays, boxes without a colour visible."""

import imageio.v3 as iio
import mujoco
import numpy as np
import pytest
from conftest import make_run

from qoselm_mj.media.arena import OBSTACLE_RGBA, preview_scenario
from qoselm_mj.media.replay import RunRenderer
from qoselm_mj.world.scenario import load_scenario


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("pictures") / "run", episodes=2)


def _window(img, fr, xy):
    """The 3 x 3 pixels around the world point xy (camera of the last render)."""
    col, row = fr.project(np.array([xy]))[0]
    r, c = int(round(row)), int(round(col))
    return img[r - 1:r + 2, c - 1:c + 2].reshape(-1, 3).astype(int)


def _px(img, fr, xy):
    return _window(img, fr, xy).mean(axis=0)


def test_heading_arrow_points_along_the_robot_yaw(run):
    with RunRenderer(run, (640, 480)) as rr:
        ep = rr.episode("first", "train")
        t = ep.steps // 2
        img = list(rr.frames(ep, "top", text=False))[t]
        x, y, yaw = ep.pose[t]
        L = 0.45  # heading_arrow's length for a 10 m arena
        u = np.array([np.cos(yaw), np.sin(yaw)])
        ahead = _window(img, rr.renderer, (x, y) + 0.6 * L * u)
        behind = _window(img, rr.renderer, (x, y) - 0.6 * L * u)
    dark = lambda w: (w.max(axis=1) < 90).any()  # noqa: E731  the arrow's outline
    white = lambda w: (w.min(axis=1) > 225).any()  # noqa: E731
    assert dark(ahead) and white(ahead), ahead
    assert not dark(behind), behind  # (behind it: floor and the red route)


def test_beams_stand_out_from_the_floor(run):
    from qoselm_mj.media.frame import beam_segments

    with RunRenderer(run, (640, 480)) as rr:
        ep = rr.episode("first", "train")
        plain = next(iter(rr.frames(ep, "top", text=False)))
        beams = next(iter(rr.frames(ep, "top", beams=True, text=False)))
        m = rr.model
        d = mujoco.MjData(m)
        d.qpos[:] = ep.qpos[0]
        mujoco.mj_forward(m, d)
        segs = beam_segments(m, d)
        diffs = []
        for a, b, _ in segs:
            mid = a + 0.7 * (b - a)  # 3D: the beams are drawn at the sensors' height
            w = abs(_window(beams, rr.renderer, mid) - _window(plain, rr.renderer, mid))
            diffs.append(w.sum(axis=1).max())
    # Most beams (some run under the trail or the path) differ clearly from what they cover.
    assert np.median(diffs) > 150, diffs


def test_obstacles_have_one_colour_in_previews_and_replays(run, tmp_path):
    sc = load_scenario("paper_fig7")
    preview_scenario(sc, tmp_path / "p.png")
    prev = iio.imread(tmp_path / "p.png")[..., :3]
    with RunRenderer(run, (640, 480), samples=4) as rr:
        ep = rr.episode("first", "train")
        frame = next(iter(rr.frames(ep, "top", text=False)))
        cols_prev = [_px(prev, rr.renderer, b.center) for b in sc.obstacles]
        cols_play = [_px(frame, rr.renderer, b.center) for b in sc.obstacles]
    for a in cols_prev + cols_play:
        assert abs(a - cols_prev[0]).max() < 20, (cols_prev, cols_play)
    grey = np.array(OBSTACLE_RGBA[:3]) * 255
    assert abs(cols_prev[0] - grey).max() < 90  # grey, not the file's red


def test_boxes_without_a_colour_stand_out_in_a_preview(tmp_path):
    p = tmp_path / "plain.xml"
    p.write_text("""<mujoco model="plain"><worldbody>
      <geom name="floor" type="plane" pos="5 5 0" size="5 5 0.05"/>
      <geom name="wall_s" type="box" pos="5 -0.05 0.25" size="5.1 0.05 0.25"/>
      <geom name="wall_n" type="box" pos="5 10.05 0.25" size="5.1 0.05 0.25"/>
      <geom name="wall_w" type="box" pos="-0.05 5 0.25" size="0.05 5 0.25"/>
      <geom name="wall_e" type="box" pos="10.05 5 0.25" size="0.05 5 0.25"/>
      <geom name="crate" type="box" pos="5 5 0.25" size="1 0.5 0.25" euler="0 0 20"/>
      <site name="start" pos="1 1 0"/><site name="goal" pos="9 9 0" size="0.3"/>
    </worldbody></mujoco>""")
    sc = load_scenario(p)
    preview_scenario(sc, tmp_path / "p.png")
    img = iio.imread(tmp_path / "p.png")[..., :3]
    cfg = {"scenario": str(p), "env": {"n_beams": 16, "fov": 360.0, "cutoff": 4.0,
                                       "control_timestep": 0.25}}
    with RunRenderer(None, (640, 480), cfg=cfg, scenario=sc) as rr:
        m = rr.model
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        rr.renderer.render(d, "top")
        box = _px(img, rr.renderer, (5.0, 5.0))
        floor = _px(img, rr.renderer, (2.0, 7.5))
        wall = _px(img, rr.renderer, (5.0, 10.05))
    assert floor.mean() - box.mean() > 80, (floor, box)  # MuJoCo's default grey on grey
    assert floor.mean() - wall.mean() > 80, (floor, wall)
