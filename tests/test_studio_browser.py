"""The studio's page in a real browser (headless Chromium through Playwright): drag a box
across the shortest path, resize, rotate, undo, redo, walls in a goal, save, two quick
saves, the token, the agent's path.  Skipped, saying why, where Chromium or Playwright is
missing.  The page's own timings (change -> path drawn, -> agent path drawn) are printed,
never asserted (`qoselm-mj bench studio` measures them on paper_pso14 with a run)."""

import math
import shutil
import statistics

import pytest

pytest.importorskip("tornado", reason="the studio needs the 'studio' extra (tornado)")

from qoselm_mj.studio.browser import StudioPage, chromium, why_no_browser  # noqa: E402
from qoselm_mj.studio.document import shortest  # noqa: E402
from qoselm_mj.studio.server import Server, Studio  # noqa: E402
from qoselm_mj.world.scenario import load_scenario, resolve  # noqa: E402

WHY = why_no_browser()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"browser tests skipped: {WHY}")


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


@pytest.fixture
def studio(browser):
    """start(scenario, **Studio options) -> a StudioPage on a fresh server."""
    servers, pages = [], []

    def start(scenario, **kw):
        srv = Server(Studio(scenario, **kw), port=0).start()
        servers.append(srv)
        page = StudioPage(browser, srv.url)
        pages.append(page)
        page.server = srv
        return page

    yield start
    for p in pages:
        assert p.errors == [], p.errors  # no script error on the page
        p.close()
    for s in servers:
        s.stop()


@pytest.fixture
def pso14(tmp_path):
    p = tmp_path / "pso14.xml"
    shutil.copy(resolve("paper_pso14"), p)
    return p


def _box(state, name):
    return next(b for b in state["boxes"] if b["name"] == name)


def _report(capsys, what, values):
    if values:
        with capsys.disabled():
            print(f"\n  studio page: {what}: median {statistics.median(values):.0f} ms, "
                  f"max {max(values):.0f} ms over {len(values)} changes (not asserted)")


def _planned(page, state=None):
    info = page.server.studio.doc.info()
    return shortest(state or page.state, info)


def test_drag_a_box_across_the_path_resize_rotate_undo_and_save(pso14, studio, capsys):
    original = pso14.read_bytes()
    page = studio(pso14)
    state0 = page.state
    res = page.result()
    length0 = res["path"]["length"]
    assert page.length_text() == f"{length0:.3f} m"
    assert length0 == pytest.approx(load_scenario(pso14).shortest.length, rel=1e-12)
    # The longest leg of the path; the obstacle nearest its middle goes there.
    pts = res["path"]["points"]
    legs = [(math.dist(a, b), a, b) for a, b in zip(pts, pts[1:])]
    _, a, b = max(legs)
    mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
    boxes = [bx for bx in state0["boxes"] if not bx["name"].startswith("wall")]
    box = min(boxes, key=lambda bx: math.dist((bx["x"], bx["y"]), mid))
    name = box["name"]
    page.drag((box["x"], box["y"]), mid, steps=10)
    page.wait_path()
    moved = _box(page.state, name)
    assert math.dist((moved["x"], moved["y"]), mid) < 0.1  # snapped to the 10 cm grid
    length1 = page.result()["path"]["length"]
    # The old path ran through where the box stands now: the path and its length change.
    assert abs(length1 - length0) > 1e-3
    assert page.result()["path"]["points"] != pts
    assert length1 == pytest.approx(_planned(page).length, rel=1e-12)
    assert page.length_text() == f"{length1:.3f} m" and page.length_text() != f"{length0:.3f} m"
    drag_ms = [page.bench("path", page.version)]
    after_move = page.state

    # Resize: the corner handle to 0.5 x 0.3 m half-extents (box frame), snapped.
    page.js(f"window.studio.select('box', '{name}')")
    c, s = math.cos(math.radians(moved["yaw"])), math.sin(math.radians(moved["yaw"]))
    corner = (moved["x"] + 0.5 * c - 0.3 * s, moved["y"] + 0.5 * s + 0.3 * c)
    page.drag_screen(page.handle("resize"), page.screen(*corner))
    page.wait_path()
    sized = _box(page.state, name)
    assert (sized["hx"], sized["hy"]) == pytest.approx((0.5, 0.3), abs=0.051)
    width = page.page.locator(f'rect[data-name="{name}"]').get_attribute("width")
    assert float(width) == pytest.approx(2 * sized["hx"])
    # Rotate: the round handle to 60 degrees past the box's +y side, snapped to 15.
    target = math.radians(sized["yaw"] + 90 + 60)
    page.drag_screen(page.handle("rotate"),
                     page.screen(sized["x"] + 1.5 * math.cos(target),
                                 sized["y"] + 1.5 * math.sin(target)))
    page.wait_path()
    turned = _box(page.state, name)
    assert (turned["yaw"] - sized["yaw"] - 60 + 180) % 360 - 180 == pytest.approx(0, abs=15.01)
    assert turned["yaw"] % 15 == pytest.approx(0, abs=1e-9)
    assert page.result()["path"]["length"] == pytest.approx(_planned(page).length, rel=1e-12)

    # Undo twice: rotation and resize undone; redo once, undo once.
    page.key("Control+z")
    page.key("Control+z")
    page.wait_path()
    assert page.state == after_move
    page.key("Control+y")
    page.wait_path()
    assert _box(page.state, name)["hx"] == sized["hx"]
    page.key("Control+z")
    page.wait_path()
    assert page.state == after_move
    assert page.result()["path"]["length"] == pytest.approx(length1, rel=1e-12)

    # Arrow keys move the selection one grid step; each change redraws the path.
    for key in ("ArrowLeft", "ArrowRight") * 3:
        page.key(key)
        page.wait_path()
        drag_ms.append(page.bench("path", page.version))
    assert page.state == after_move

    # Save (button): only the moved box's line differs, and scenario check passes.
    page.page.click("#save")
    page.page.wait_for_selector("body[data-saves='1']")
    assert "wrote" in page.page.inner_text("#message")
    new = pso14.read_bytes()
    old_lines, new_lines = original.splitlines(), new.splitlines()
    assert len(old_lines) == len(new_lines)
    diff = [i for i, (x, y) in enumerate(zip(old_lines, new_lines)) if x != y]
    assert len(diff) == 1 and f'name="{name}"'.encode() in new_lines[diff[0]]
    sc = load_scenario(pso14)
    assert sc.shortest.length == pytest.approx(length1, rel=1e-6)
    want = _box(after_move, name)
    assert next(b for b in sc.boxes if b.name == name).center == pytest.approx(
        (want["x"], want["y"]))
    _report(capsys, "change -> shortest path drawn (drags and arrow keys, paper_pso14)",
            [v for v in drag_ms if v is not None])


def test_walling_in_the_goal_shows_the_reachability_error_without_blocking(pso14, studio):
    page = studio(pso14)
    # A wall across the arena at y = 6 (added, then sized in the inspector) ...
    page.page.click("#add")
    page.wait_path()
    for key, value in (("x", 5), ("y", 6), ("hx", 5.2), ("hy", 0.1)):
        page.set_field(key, value)
        page.wait_path()
    assert page.problems() == ["no problems"]
    # ... and the goal dragged behind it.
    goal = page.state["goal"]
    page.drag((goal["x"], goal["y"]), (7.0, 9.0))
    page.wait_path()
    st = page.state
    assert (st["goal"]["x"], st["goal"]["y"]) == pytest.approx((7.0, 9.0))  # not blocked
    assert page.length_text() == "unreachable"
    assert any("unreachable" in p for p in page.problems())
    page.wait_check()
    assert "scenario check fails" in page.page.inner_text("#check")
    assert "unreachable" in page.page.inner_text("#check")
    assert page.page.locator("circle.goal-disc.bad").count() == 1
    # Undo: reachable again.
    page.key("Control+z")
    page.wait_path()
    assert page.length_text().endswith(" m") and page.problems() == ["no problems"]
    # Select the wall with a click and delete it by keyboard.
    page.click_world(2.0, 6.0)
    assert page.page.inner_text("#selection-name") == "box_1"
    page.key("Delete")
    page.wait_path()
    assert len(page.state["boxes"]) == len(load_scenario(pso14).boxes)


def test_the_token_is_required(pso14, studio, browser):
    page = studio(pso14)
    base = page.server.url.split("?")[0]
    other = browser.new_page()
    try:
        r = other.goto(base)
        assert r.status == 403 and "token" in other.inner_text("body")
        r = other.goto(base + "?token=guess")
        assert r.status == 403
    finally:
        other.close()
    status = page.js("fetch('/api/state', {method: 'POST', headers: {'Content-Type': "
                     "'application/json'}, body: '{}'}).then(r => r.status)")
    assert status == 403


def test_two_rapid_saves_lose_nothing(pso14, studio):
    page = studio(pso14)
    g0 = page.state["goal"]
    page.click_world(g0["x"], g0["y"])  # select the goal
    page.key("ArrowLeft")  # change A (one 10 cm step)
    page.key("Control+s")
    page.key("ArrowDown")  # change B, saved at once
    page.key("Control+s")
    page.page.wait_for_selector("body[data-saves='2']", timeout=30_000)
    sc = load_scenario(pso14)
    assert sc.goal == pytest.approx((g0["x"] - 0.1, g0["y"] - 0.1))
    assert "wrote" in page.page.inner_text("#message")


def test_the_agent_path_is_drawn_after_each_change(tmp_path, studio, capsys):
    from conftest import make_run

    run = tmp_path / "run"
    make_run(run, episodes=2, time_limit=8.0)
    arena = tmp_path / "fig7.xml"
    shutil.copy(resolve("paper_fig7"), arena)
    page = studio(arena, run=run)
    page.wait_agent()
    assert page.page.locator("#agent-path").count() == 1
    first = page.js("window.studio.agent")
    assert first["outcome"] in ("success", "collision", "timeout")
    ms = []
    start = page.state["start"]
    page.click_world(start["x"], start["y"])
    for key in ("ArrowRight", "ArrowUp", "ArrowLeft"):
        page.key(key)
        page.wait_path()
        page.wait_agent()
        ms.append(page.bench("agent", page.version))
        drawn = page.js("window.studio.agent")
        s = page.state["start"]
        assert drawn["points"][0] == pytest.approx([s["x"], s["y"]], abs=2e-3)
    assert "steps" in page.page.inner_text("#agent-info")
    _report(capsys, "change -> agent path drawn (paper_fig7, a 2-episode TD run)",
            [v for v in ms if v is not None])


def test_the_readme_walkthrough_move_three_boxes_save_and_train(tmp_path, studio, monkeypatch):
    from qoselm_mj.cli import main

    monkeypatch.chdir(tmp_path)
    page = studio("paper_pso14", output="my_arena.xml")
    assert "saves to my_arena.xml" in page.page.inner_text("#target")
    moved = {"obstacle_01": (2.9, 2.6), "obstacle_03": (1.9, 4.4), "obstacle_14": (4.3, 8.4)}
    for name, xy in moved.items():
        b = _box(page.state, name)
        page.drag((b["x"], b["y"]), xy)
        page.wait_path()
    assert page.problems() == ["no problems"]
    page.page.click("#save")
    page.page.wait_for_selector("body[data-saves='1']")
    shipped = resolve("paper_pso14").read_bytes().splitlines()
    mine = (tmp_path / "my_arena.xml").read_bytes().splitlines()
    diff = [i for i, (x, y) in enumerate(zip(shipped, mine)) if x != y]
    assert len(shipped) == len(mine) and len(diff) == 3
    assert all(any(f'name="{n}"'.encode() in mine[i] for n in moved) for i in diff)
    assert main(["scenario", "check", "my_arena.xml"]) == 0
    assert main(["train", "--algo", "td", "--scenario", "my_arena.xml", "--episodes", "2",
                 "--seed", "0", "--set", "env.time_limit=5", "--quiet"]) == 0
    assert (tmp_path / "runs" / "td_my_arena_s0" / "config.toml").exists()
