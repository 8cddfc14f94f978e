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
        # behind: beyond the robot's disc (radius 0.2 m, rim to 0.23 m), as far as the
        # arrow's tip is ahead
        behind = _window(img, rr.renderer, (x, y) - 0.8 * L * u)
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


def _orange(img):
    f = img.reshape(-1, 3).astype(int)
    return (f[:, 0] > 200) & (f[:, 1] > 120) & (f[:, 1] < 235) & (f[:, 2] < 90)


def test_top_view_shows_the_robot_and_frames_the_arena_clear_of_text_and_controls(run):
    """The robot is an orange disc of at least 2 % of the arena under its arrow (not a
    7 px dot); the arena starts below the text band and ends above the bottom seventh,
    where a paused browser video draws its controls (1/7 of the height)."""
    from qoselm_mj.media.frame import text_band_px

    with RunRenderer(run, (640, 480)) as rr:
        ep = rr.episode("first", "train")
        t = ep.steps // 2
        img = list(rr.frames(ep, "top"))[t]
        x, y, _ = ep.pose[t]
        fr = rr.renderer
        xmin, ymin, xmax, ymax = rr.scenario.bounds
        (c0, r0), (c1, r1) = fr.project(np.array([[xmin, ymax], [xmax, ymin]]))
        col, row = fr.project(np.array([[x, y]]))[0]
        r_px = abs(fr.project(np.array([[x + 0.2, y]]))[0][0] - col)  # 0.2 m: 2 % of 10 m
    rr_, cc = np.mgrid[0:480, 0:640]
    near = ((rr_ - row) ** 2 + (cc - col) ** 2 <= (1.3 * r_px) ** 2).ravel()
    orange = _orange(img)
    assert orange[near].sum() > 0.5 * np.pi * r_px ** 2, (orange[near].sum(), r_px)
    assert orange[~near].sum() < 20  # nothing else is that orange
    assert r0 >= text_band_px(480) and r1 <= 480 - 480 // 7, (r0, r1)
    assert 0 <= c0 and c1 <= 640


def test_chase_view_boxes_are_grey_not_black(run):
    """Seen by the chase camera, a box's top was dark grey (about 80 of 255) and its sides
    near-black: now the top is the grey of the top view and the model is restored after."""
    tops = []
    with RunRenderer(run, (640, 480)) as rr:
        ep = rr.episode("first", "train")
        boxes = rr.scenario.obstacles
        for f in rr.frames(ep, "chase", text=False):
            for b in boxes:  # the centre of each box's top face, where it is in view
                col, row = rr.renderer.project(np.array([[*b.center[:2], 0.5]]))[0]
                if 20 < col < 620 and 20 < row < 460:
                    tops.append(f[int(row) - 1:int(row) + 2, int(col) - 1:int(col) + 2]
                                .reshape(-1, 3).mean())
        assert np.isclose(rr.model.geom_rgba, OBSTACLE_RGBA).all(axis=1).any()  # restored
    assert len(tops) > 10
    assert np.median(tops) > 120, np.percentile(tops, [10, 50, 90])


def test_preview_counts_walls_beside_obstacles(tmp_path, monkeypatch):
    """hand_u_trap's U is walls: the preview's line says so, not '0 obstacles' alone."""
    from qoselm_mj.media import frame

    said = []
    real = frame.draw_text
    monkeypatch.setattr(frame, "draw_text", lambda img, text: said.append(text) or real(img, text))
    preview_scenario(load_scenario("hand_u_trap"), tmp_path / "u.png")
    assert said and "0 obstacles, 7 walls" in said[0], said
