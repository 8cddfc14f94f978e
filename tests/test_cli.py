"""The command line's conventions: --version, python -m, a bare command lists the commands,
every option's help shows its default, Ctrl-C names the resume command, demo says it
reused a run."""

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from qoselm_mj.cli import _Formatter, build_parser, main
from qoselm_mj.training.rundir import RunDir

COMMANDS = ("list", "scenario", "demo", "bench", "train", "evaluate", "render", "report",
            "reproduce")


def test_bare_command_prints_usage_and_the_commands(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: qoselm-mj") and "required" not in out
    assert all(f"    {c}" in out for c in COMMANDS)


def test_bare_group_lists_its_commands_on_stderr(capsys, tmp_path):
    assert main(["scenario"]) == 2
    err = capsys.readouterr().err
    assert "usage: qoselm-mj scenario" in err and all(c in err for c in ("check", "new", "edit"))
    assert main(["scenario", "edit", str(tmp_path / "x.xml")]) == 2
    err = capsys.readouterr().err
    assert all(c in err for c in ("add", "move", "rotate", "resize", "remove"))


def test_version_and_python_dash_m(capsys):
    from qoselm_mj import __version__

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith(f"qoselm-mj {__version__} (mujoco ")
    r = subprocess.run([sys.executable, "-m", "qoselm_mj", "--version"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith(f"qoselm-mj {__version__}")
    r = subprocess.run([sys.executable, "-m", "qoselm_mj", "list"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "paper_fig7" in r.stdout


def test_every_command_is_registered_one_way():
    # Each command comes from one register_cli(sub, parser_class) function (cli's own four
    # and the modules'), and build_parser adds nothing else.
    from qoselm_mj import cli

    names = []
    for register in cli._command_registrars():
        sub = argparse.ArgumentParser().add_subparsers()
        register(sub, cli._Parser)
        assert len(sub.choices) == 1, register
        names += list(sub.choices)
    top = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert names == list(top.choices) and names[:len(COMMANDS)] == list(COMMANDS)


def _walk(parser, path=("qoselm-mj",)):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _walk(sp, path + (name,))
        elif not isinstance(a, (argparse._HelpAction, argparse._VersionAction)):
            yield " ".join(path), a


def test_every_option_has_help_that_shows_its_default():
    fmt = _Formatter("x")
    bad = []
    for where, a in _walk(build_parser()):
        name = a.option_strings[0] if a.option_strings else a.dest
        text = fmt._get_help_string(a) if a.help else ""
        takes_value = bool(a.option_strings) and a.nargs != 0
        if not text or (takes_value and not a.required and "default" not in text.lower()):
            bad.append(f"{where} {name}: {text!r}")
    assert not bad, "\n".join(bad)


def test_help_shows_the_default_value(capsys):
    assert main(["evaluate", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "--episodes EPISODES greedy episodes, as SB3's evaluate_policy" in out
    assert "(default: 10)" in out and "--heading-noise HEADING_NOISE" in out


def test_evaluate_defaults_to_ten_episodes():
    args = build_parser().parse_args(["evaluate", "runs/x"])
    assert args.episodes == 10


def test_ctrl_c_names_the_resume_command_and_it_works(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "qoselm_mj", "train", "--algo", "td", "--episodes", "30",
           "--set", "env.time_limit=8.0", "--out", str(out), "--quiet"]
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120

        def done_episodes():
            try:
                return RunDir(out).status()["episodes_done"]
            except Exception:  # not written yet (or being replaced)
                return 0

        while done_episodes() < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert done_episodes() >= 1, "no episode finished"
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    line = err.strip().splitlines()[-1]
    hint = f"qoselm-mj train --out {out} --resume"
    assert line == f"qoselm-mj: interrupted; resume with: {hint}"
    done = RunDir(out).status()["episodes_done"]
    assert 0 < done < 30
    r = subprocess.run([sys.executable, "-m", "qoselm_mj", *hint.split()[1:], "--quiet"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert RunDir(out).status() == {"episodes_done": 30, "episodes_planned": 30,
                                    "complete": True}


def test_ctrl_c_inside_an_episodes_writes_waits_for_them():
    """The writes of one episode (episode file, checkpoint, metrics, status) land
    together: a SIGINT in the middle is raised only after the block."""
    from qoselm_mj.fileio import deferred_interrupt

    finished = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # delivered by now; without the guard it is raised here
            finished.append(True)
    assert finished == [True]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_held_ctrl_c_is_not_lost_and_goes_to_the_handler_it_was_for():
    from qoselm_mj.fileio import deferred_interrupt

    with pytest.raises(KeyboardInterrupt):  # the block failing does not drop the Ctrl-C
        with deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            raise OSError("disk full")
    calls = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: calls.append(signum))
    try:
        with deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            assert calls == []  # held while the block runs
        assert calls == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_before_a_run_exists_names_nothing(monkeypatch, capsys, tmp_path):
    import qoselm_mj.training.train as T

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "train", interrupted)
    assert main(["train", "--out", str(tmp_path / "r"), "--quiet"]) == 130
    assert capsys.readouterr().err.strip() == "qoselm-mj: interrupted"


def test_demo_says_it_reused_the_finished_run(tmp_path, monkeypatch, capsys):
    import qoselm_mj.media.replay as R
    import qoselm_mj.media.report as P

    class FakeRenderer:  # the video and the report are tested elsewhere
        def __init__(self, run):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

        def episode(self, which):
            return type("E", (), {"outcome": "timeout"})()

        def video(self, ep, path, fps):
            Path(path).write_bytes(b"")

    monkeypatch.setattr(R, "RunRenderer", FakeRenderer)
    monkeypatch.setattr(P, "write_report", lambda runs, out, video: {"path": str(out)})
    out = tmp_path / "demo"
    assert main(["demo", "--episodes", "1", "--out", str(out), "--quiet"]) == 0
    assert "reusing" not in capsys.readouterr().out
    assert main(["demo", "--episodes", "1", "--out", str(out), "--quiet"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith(f"reusing the finished run in {out}")
