"""Scenario files: shipped ones, the generator, editing, and every class of bad input."""

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from qoselm_mj.cli import main
from qoselm_mj.world.editing import EditError, ScenarioEditor
from qoselm_mj.world.generator import GenerationError, generate
from qoselm_mj.world.scenario import (
    ScenarioError,
    load_scenario,
    scenario_xml,
    shipped_scenarios,
)

BASE = scenario_xml("base", (0, 0, 10, 10),
                    [("box_a", (5.0, 5.0), (0.5, 0.5), 0.0),
                     ("box_b", (3.0, 7.0), (0.4, 0.8), 30.0)],
                    (1.0, 1.0, 45.0), (9.0, 9.0), 0.3)


def _write(tmp_path, text, name="s.xml"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def _err(path) -> str:
    with pytest.raises(ScenarioError) as ei:
        load_scenario(path)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)), msg
    return msg


def test_shipped_scenarios_load():
    names = set(shipped_scenarios())
    assert {"paper_fig7", "paper_pso10", "paper_pso14"} <= names
    fig7 = load_scenario("paper_fig7")
    assert len(fig7.obstacles) == 4 and len(fig7.walls) == 4
    sizes = sorted(b.half[0] * 2 for b in fig7.obstacles)
    assert sizes[0] < 0.7 < sizes[1]  # one small and three large squares
    assert all(abs(b.half[0] - b.half[1]) < 1e-12 for b in fig7.obstacles)
    assert len(load_scenario("paper_pso10").obstacles) == 10
    p14 = load_scenario("paper_pso14")
    p10 = load_scenario("paper_pso10")
    assert len(p14.obstacles) == 14
    assert p14.goal != p10.goal
    assert {b.center for b in p14.obstacles}.isdisjoint({b.center for b in p10.obstacles})
    for sc in (fig7, p10, p14):
        assert sc.shortest is not None and sc.shortest.length > 5


def test_base_is_valid(tmp_path):
    sc = load_scenario(_write(tmp_path, BASE))
    assert sc.start == pytest.approx((1.0, 1.0, 0.7853981633974483))
    assert sc.goal == (9.0, 9.0) and sc.goal_radius == 0.3
    assert [b.name for b in sc.obstacles] == ["box_a", "box_b"]
    assert sc.obstacles[1].yaw == pytest.approx(0.5235987755982988)


# ------------------------------------------------------------------ bad input, each class

@pytest.mark.parametrize("content,needle", [
    ("", "empty file"),
    ("   \n\n", "empty file"),
    ("this is not xml at all", "not well-formed XML"),
    (BASE[: len(BASE) // 2], "truncated"),
    (b"<mujoco>\xff\xfe</mujoco>", "not UTF-8"),
    ("<robot><link/></robot>", "expected <mujoco>"),
    (BASE.replace('<site name="start"', '<sitex name="start"'), "MuJoCo rejects"),
    (BASE.replace('type="box" rgba="0.78', 'type="bxo" rgba="0.78'), "MuJoCo rejects"),
    (BASE.replace('<site name="start"', '<site name="begin"'), "no <site name=\"start\">"),
    (BASE.replace('<site name="goal"', '<site name="target"'), "no <site name=\"goal\">"),
    (BASE.replace('name="box_b"', 'name="box_a"'), "repeated name 'box_a'"),
    (BASE.replace('pos="1 1 0" euler', 'pos="-3 1 0" euler'), "start (-3, 1) is outside the arena"),
    (BASE.replace('pos="1 1 0" euler', 'pos="5 5 0" euler'), "start (5, 5) is inside box 'box_a'"),
    (BASE.replace('pos="1 1 0" euler', 'pos="5.6 5 0" euler'), "start (5.6, 5) is 0.100 m from box 'box_a'"),
    (BASE.replace('<site name="goal" pos="9 9 0"', '<site name="goal" pos="5 5 0"'), "goal (5, 5) is inside box 'box_a'"),
    (BASE.replace('<site name="goal" pos="9 9 0"', '<site name="goal" pos="12 9 0"'), "goal (12, 9) is outside the arena"),
    (BASE.replace('size="0.5 0.5 0.25"', 'size="0 0.5 0.25"'), "size 0 must be positive"),
    (BASE.replace('size="0.5 0.5 0.25"', 'size="-0.5 0.5 0.25"'), "must be positive"),
    (BASE.replace('size="0.5 0.5 0.25"', 'size="nan 0.5 0.25"'), "is not finite"),
    (BASE.replace('pos="5 5 0.25"', 'pos="inf 5 0.25"'), "is not finite"),
    (BASE.replace('pos="5 5 0.25"', 'pos="5 -INF 0.25"'), "is not finite"),
    (BASE.replace('size="0.3 0.005"', 'size="NaN 0.005"'), "is not finite"),
    (BASE.replace("<worldbody>", '<worldbody>\n    <include file="missing_part.xml"/>'), "missing_part.xml"),
    (BASE.replace('class="obstacle" pos="5 5 0.25" size="0.5 0.5 0.25"',
                  'type="cylinder" pos="5 5 0.25" size="0.5 0.25"'), "is a cylinder; obstacles must be boxes"),
    (BASE.replace('class="obstacle" pos="5 5 0.25" size="0.5 0.5 0.25"',
                  'type="sphere" pos="5 5 0.25" size="0.5"'), "is a sphere; obstacles must be boxes"),
    (BASE.replace('size="0.5 0.5 0.25"/>', 'size="0.5 0.5 0.25" euler="30 0 0"/>'), "is tilted"),
    (BASE.replace('pos="5 5 0.25" size="0.5 0.5 0.25"', 'pos="5 5 0.05" size="0.5 0.5 0.05"'), "tall"),
    (BASE.replace('pos="5 5 0.25" size="0.5 0.5 0.25"', 'pos="5 5 1.25" size="0.5 0.5 0.25"'), "floats"),
    (BASE.replace('size="0.3 0.005"', 'size="0.01 0.005"'), "goal radius"),
    (BASE.replace('<geom name="floor" type="plane" pos="5 5 0" size="5 5 0.05"', '<geom name="floor" type="plane" pos="5 5 0" size="0 0 0.05"'), "infinite size"),
    (BASE.replace('<geom name="floor" type="plane"', '<geom name="floor" type="box"'), "no floor"),
    (BASE.replace("</worldbody>", '<body name="cart"><joint name="slide" type="slide"/><geom type="box" size="0.1 0.1 0.3" pos="7 2 0.3"/></body></worldbody>'), "can move"),
])
def test_bad_input_class(tmp_path, content, needle):
    p = _write(tmp_path, content)
    msg = _err(p)
    assert needle in msg, msg


def test_unreachable_goal(tmp_path):
    # A barrier across the whole arena between start and goal.
    text = scenario_xml("blocked", (0, 0, 10, 10), [("barrier", (5.0, 5.0), (0.1, 5.0), 0.0)],
                        (1.0, 1.0, 45.0), (9.0, 9.0), 0.3)
    assert "unreachable" in _err(_write(tmp_path, text))
    # A gap narrower than the robot's disc is as good as none.
    gap = scenario_xml("gap", (0, 0, 10, 10), [("north", (5.0, 7.575), (0.1, 2.425), 0.0),
                                              ("south", (5.0, 2.425), (0.1, 2.425), 0.0)],
                       (1.0, 1.0, 45.0), (9.0, 9.0), 0.3)
    assert "unreachable" in _err(_write(tmp_path, gap, "gap.xml"))


def test_missing_path_and_directory(tmp_path):
    assert "no such file" in _err(tmp_path / "nope.xml")
    assert "is a directory" in _err(tmp_path)


def test_unknown_shipped_name():
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("paper_fig99")


def test_absurd_sizes_are_refused_quickly(tmp_path):
    many = '<geom type="box" size=".1 .1 .3" pos="3 3 .3"/>\n' * 300_000
    p = _write(tmp_path, BASE.replace("</worldbody>", many + "</worldbody>"))
    t = time.perf_counter()
    assert "more than 2000 geoms" in _err(p)
    assert time.perf_counter() - t < 30
    huge = _write(tmp_path, BASE.replace("</worldbody>", many * 2 + "</worldbody>"), "huge.xml")
    assert "limited to 20 MB" in _err(huge)
    rep = BASE.replace("</worldbody>", '<replicate count="1000" offset="0.001 0 0">'
                       '<replicate count="1000" offset="0 0.001 0"><geom type="box" '
                       'size="0.1 0.1 0.3" pos="3 3 0.3"/></replicate></replicate></worldbody>')
    p2 = _write(tmp_path, rep, "rep.xml")
    assert "more than" in _err(p2)


@contextlib.contextmanager
def _without_root():
    """As root (CI runs as root), read files as the user nobody: the effective uid drops
    to 65534 and root's right to read any file with it; the real uid stays 0, so the
    effective one comes back after.  As any other user, nothing changes."""
    if os.geteuid() != 0:
        yield
        return
    os.seteuid(65534)
    try:
        yield
    finally:
        os.seteuid(0)


def test_unreadable_file():
    # a folder nobody may enter (pytest's tmp_path is root's alone), a file no one may read
    folder = Path(tempfile.mkdtemp(prefix="qoselm-unreadable-"))
    try:
        folder.chmod(0o755)
        p = _write(folder, BASE)
        p.chmod(0)
        with _without_root():
            assert "cannot read: Permission denied" in _err(p)
        p.chmod(0o644)
        assert load_scenario(p).name  # the same file, readable again
    finally:
        shutil.rmtree(folder)


def test_include_of_a_good_file_works(tmp_path):
    (tmp_path / "part.xml").write_text(
        '<mujoco><worldbody><geom name="inc_box" type="box" pos="7 3 0.25" '
        'size="0.3 0.3 0.25"/></worldbody></mujoco>')
    text = BASE.replace("</worldbody>", '<include file="part.xml"/></worldbody>')
    # MuJoCo's <include> takes a whole file at the top level of <mujoco>.
    text = text.replace('<include file="part.xml"/></worldbody>', "</worldbody>")
    text = text.replace("</mujoco>", '<include file="part.xml"/></mujoco>')
    sc = load_scenario(_write(tmp_path, text))
    assert "inc_box" in [b.name for b in sc.obstacles]


# ------------------------------------------------------------------------- generator

@pytest.mark.parametrize("seed", range(12))
def test_generated_scenarios_are_reachable_and_deterministic(tmp_path, seed):
    n = 5 + seed
    text = generate(n, seed)
    assert text == generate(n, seed)
    sc = load_scenario(_write(tmp_path, text, f"g{seed}.xml"))
    assert len(sc.obstacles) == n
    assert sc.shortest is not None


def test_generator_differs_by_seed_and_refuses_impossible_requests():
    assert generate(10, 1) != generate(10, 2)
    with pytest.raises(GenerationError, match="could only place"):
        generate(300, 0, arena=(4, 4), max_tries=2000)
    with pytest.raises(GenerationError, match="--obstacles"):
        generate(-1, 0)
    with pytest.raises(GenerationError, match="--arena"):
        generate(3, 0, arena=(1, 100))


# ------------------------------------------------------------------------- editing

def test_edits_keep_the_rest_of_the_file(tmp_path):
    text = BASE.replace("<worldbody>", "<worldbody>\n    <!-- my own comment -->")
    p = _write(tmp_path, text)
    ed = ScenarioEditor(p)
    ed.move("box_a", 5.5, 4.5, yaw=20)
    ed.resize("box_b", 0.3, 0.6)
    ed.add_box("box_c", 7.0, 3.0, 0.4, 0.4, yaw=10)
    ed.move("goal", 8.5, 9.0)
    ed.move("start", 1.2, 1.0, yaw=30)
    ed.resize("goal", radius=0.4)
    sc = ed.save()
    new = p.read_text()
    assert "<!-- my own comment -->" in new
    old_lines = [ln for ln in text.splitlines() if not any(k in ln for k in
                 ("box_a", "box_b", '"goal"', '"start"'))]
    new_lines = new.splitlines()
    for ln in old_lines:
        assert ln in new_lines
    assert sc.goal == (8.5, 9.0) and sc.goal_radius == 0.4
    names = {b.name: b for b in sc.obstacles}
    assert names["box_a"].center == (5.5, 4.5)
    assert names["box_c"].half == (0.4, 0.4)
    assert names["box_b"].half == (0.3, 0.6)
    ed = ScenarioEditor(p)
    ed.remove("box_c")
    sc = ed.save()
    assert "box_c" not in p.read_text()
    assert len(sc.obstacles) == 2


def test_rejected_edit_writes_nothing(tmp_path):
    p = _write(tmp_path, BASE)
    before = p.read_bytes()
    ed = ScenarioEditor(p)
    ed.move("start", 5.0, 5.0)  # into box_a
    with pytest.raises(EditError, match="nothing written.*inside box 'box_a'"):
        ed.save()
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.xml"]
    with pytest.raises(EditError, match="no geom or site named"):
        ScenarioEditor(p).move("nope", 1, 1)
    with pytest.raises(EditError, match="already exists"):
        ScenarioEditor(p).add_box("box_a", 1, 1, 1, 1)


def test_edit_keeps_the_file_mode(tmp_path):
    p = _write(tmp_path, BASE)
    p.chmod(0o644)
    ed = ScenarioEditor(p)
    ed.move("goal", 8.5, 9.0)
    ed.save()
    assert p.stat().st_mode & 0o777 == 0o644


def test_generated_names_are_escaped(tmp_path, capsys):
    out = tmp_path / "x&y.xml"
    assert main(["scenario", "new", "--obstacles", "3", "--seed", "1", "-o", str(out)]) == 0
    assert load_scenario(out).name == "x&y"


def test_edit_respects_radian_compiler(tmp_path):
    text = BASE.replace("<default>", '<compiler angle="radian"/>\n  <default>', 1)
    text = text.replace('euler="0 0 30"', 'euler="0 0 0.5235987755982988"')
    text = text.replace('euler="0 0 45"', 'euler="0 0 0.7853981633974483"')
    p = _write(tmp_path, text)
    ed = ScenarioEditor(p)
    ed.rotate("box_a", 90.0)
    sc = ed.save()
    assert {b.name: b for b in sc.obstacles}["box_a"].yaw == pytest.approx(1.5707963, abs=1e-6)


# ------------------------------------------------------------------------- CLI

def test_cli_check_and_errors(tmp_path, capsys):
    good = _write(tmp_path, BASE, "good.xml")
    assert main(["scenario", "check", str(good)]) == 0
    out = capsys.readouterr().out
    assert "2 obstacles" in out and "shortest path" in out
    bad = _write(tmp_path, "", "bad.xml")
    assert main(["scenario", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.xml: empty file" in err and "Traceback" not in err


def test_cli_new_refuses_overwrite_and_preview(tmp_path, capsys):
    out = tmp_path / "gen.xml"
    assert main(["scenario", "new", "--obstacles", "8", "--seed", "3", "-o", str(out)]) == 0
    first = out.read_bytes()
    assert main(["scenario", "new", "--obstacles", "9", "--seed", "4", "-o", str(out)]) == 2
    assert out.read_bytes() == first
    assert "--force" in capsys.readouterr().err
    assert main(["scenario", "new", "--obstacles", "9", "--seed", "4", "-o", str(out), "--force"]) == 0
    assert out.read_bytes() != first
    png = tmp_path / "gen.png"
    assert main(["scenario", "preview", str(out), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["scenario", "preview", str(out), "-o", str(tmp_path / "no" / "x.png")]) == 2
    assert main(["scenario", "preview", str(out), "-o", str(png), "--size", "100x100"]) == 2


def test_cli_edit(tmp_path, capsys):
    p = _write(tmp_path, BASE)
    assert main(["scenario", "edit", str(p), "add", "box_z", "--pos", "7", "2",
                 "--size", "0.3", "0.3"]) == 0
    assert "box_z" in p.read_text()
    before = p.read_bytes()
    assert main(["scenario", "edit", str(p), "move", "goal", "--pos", "5", "5"]) == 2
    assert p.read_bytes() == before
    assert main(["scenario", "edit", str(p), "resize", "box_z"]) == 2
    assert main(["scenario", "edit", str(p), "remove", "box_z"]) == 0
    assert "box_z" not in p.read_text()


def test_cli_list(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "paper_fig7" in out and "paper_pso14" in out


def test_console_script_bad_flag_is_one_line():
    r = subprocess.run([sys.executable, "-m", "qoselm_mj.cli", "scenario", "new", "--bogus"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
