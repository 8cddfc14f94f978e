"""README.md, run as a newcomer runs it: top to bottom, in a fresh folder.

* Its ```python blocks run in order in one namespace (found by mktestdocs'
  `grab_code_blocks`, the maintained reader of Markdown code fences), in a fresh folder.
  A block that imports stable_baselines3 is skipped when the bench extra is missing.
* Its ```bash lines run in the order written, as commands, in one fresh folder (test
  `test_readme_shell_lines_in_order`, marked slow).  Each line must exit 0, and every
  file or folder a line names with `-o` / `--out` must exist after it.  SKIP names the
  lines that are not run, and why (setting up the environment this test runs in, the test
  suite itself, a Ray cluster, a server); NEEDS the lines that need something optional,
  skipped without it.  Where a line takes minutes, CUTS appends flags that give it a
  smaller budget (argparse keeps the last value given); set QOSELM_MJ_README_FULL=1 to run
  every line at the budget written.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

mktestdocs = pytest.importorskip("mktestdocs",
                                 reason="reads README.md with mktestdocs (the 'dev' extra)")

README = Path(__file__).resolve().parents[1] / "README.md"
FULL = os.environ.get("QOSELM_MJ_README_FULL") == "1"

# (pattern, reason): lines not run.
SKIP = (
    (r"^python3 -m venv .*pytest", "the test suite itself (this test is part of it)"),
    (r"^(\.venv/bin/)?pip install", "installs into the environment this test runs in"),
    (r"^ray ", "starts or stops a Ray cluster (tests/test_executor.py runs a local Ray)"),
    (r"--address HEAD:6379", "needs a Ray cluster at HEAD"),
    (r"^tensorboard ", "a server that runs until stopped (tests/test_tblog.py reads its files)"),
    (r"^qoselm-mj studio ", "a server that runs until stopped (tests/test_studio_browser.py "
                            "drives it in Chromium, the README's walkthrough included)"),
    (r"^tools/mutation/run", "the mutation test: tens of minutes to hours, the suite's "
                             "fast tests once per mutant (not in CI)"),
)
# (pattern, replacement argv): the environment is what CI (.ci/run) set up; run the command.
REPLACE = (
    (r"^python3 -m venv .*\.venv/bin/qoselm-mj demo$", ["qoselm-mj", "demo"]),
)
# (pattern, what it needs, available?)
NEEDS = (
    (r"bench cartpole|--algo dqn", "the bench extra (stable_baselines3)",
     lambda: importlib.util.find_spec("stable_baselines3") is not None),
    (r"qoselm-mj view", "Xvfb (apt-get install -y xvfb)",
     lambda: shutil.which("xvfb-run") is not None),
)
# (pattern, flags appended unless QOSELM_MJ_README_FULL=1): lines that take minutes.
CUTS = (
    (r"^qoselm-mj train --algo q-oselm --scenario paper_fig7 --episodes 60\b",
     ["--episodes", "12"]),  # 12: the Videos section renders episode 12
    (r"^qoselm-mj train --algo td ", ["--episodes", "12"]),
    (r"^qoselm-mj train --algo pso-elm ", ["--episodes", "2"]),
    (r"^qoselm-mj train .*--tensorboard", ["--episodes", "3"]),
    # one run per configuration at the quick budgets (tests/test_experiments.py runs the
    # same in the suite: these lines then reuse nothing of it, but take a minute, not ten)
    (r"^qoselm-mj reproduce (?!.*--quick)", ["--quick", "--runs", "1"]),
    (r"^qoselm-mj reproduce .*--quick", ["--runs", "1"]),
    (r"^qoselm-mj bench env", ["--steps", "200"]),
    (r"qoselm-mj view", ["--seconds", "6"]),
)
# Lines too long for CI with no flag to cut them: run only with QOSELM_MJ_README_FULL=1.
FULL_ONLY = (
    (r"^qoselm-mj bench (all|sweep|learn|render|acrobot|mountaincar|cartpole)", "minutes of benchmarks (tests/test_bench.py runs "
                                           "them small)"),
)
# A viewer line runs until its window is closed: always close it.
ALWAYS = ((r"^qoselm-mj view --run \S+\s*$", ["--seconds", "40"]),)


def fenced(lang: str) -> list[str]:
    return mktestdocs.grab_code_blocks(README.read_text(encoding="utf-8"), lang=lang)


def shell_lines() -> list[str]:
    """Every command line of the ```bash blocks, continuation lines joined, comments and
    blank lines dropped, in README order."""
    out = []
    for block in fenced("bash"):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words:
                out.append(shlex.join(words))
    return out


def plan(line: str):
    """(argv or None, why not run / what was cut)."""
    for pat, why in SKIP:
        if re.search(pat, line):
            return None, f"skipped: {why}"
    argv = shlex.split(line)
    for pat, repl in REPLACE:
        if re.search(pat, line):
            argv = list(repl)
    for pat, what, have in NEEDS:
        if re.search(pat, line) and not have():
            return None, f"skipped: needs {what}"
    note = ""
    if not FULL:
        for pat, why in FULL_ONLY:
            if re.search(pat, line):
                return None, f"skipped: {why}; QOSELM_MJ_README_FULL=1 runs it"
        for pat, extra in CUTS:
            if re.search(pat, line):
                argv += extra
                note = f"cut: {' '.join(extra)}"
    for pat, extra in ALWAYS:
        if re.search(pat, line) and "--seconds" not in argv:
            argv += extra
    if re.search(r"qoselm-mj view", line):  # a virtual screen of its own (-a: a free one)
        argv = ["xvfb-run", "-a", *(argv[1:] if argv[0] == "xvfb-run" else argv)]
    return argv, note


def named_outputs(argv: list[str]) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("-o", "--output", "--out")]


def test_readme_lines_are_found_and_every_rule_matches_a_line():
    """The tables above name README lines that exist (a rule that matches nothing means
    the README changed under them)."""
    lines = shell_lines()
    assert len(lines) > 30 and lines[0].startswith("python3 -m venv")
    for pat, *_ in SKIP + REPLACE + NEEDS + CUTS + FULL_ONLY + ALWAYS:
        assert any(re.search(pat, ln) for ln in lines), f"no README line matches {pat!r}"
    # the scenario file is made before it is checked (README order)
    idx = {ln.split(" -o ")[0]: i for i, ln in enumerate(lines)}
    assert idx["qoselm-mj scenario new --obstacles 12 --seed 7"] < idx[
        "qoselm-mj scenario check my_arena.xml"]


def test_ci_runs_the_readmes_second_command():
    """.ci/run ends with the README's second command, word for word."""
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8").strip().splitlines()[-1]
    assert shlex.join(shlex.split(ci)) == shell_lines()[1]
    assert "bench" in ci and " -rs" in ci  # the DQN tests run; every skip says why


@pytest.fixture(scope="module")
def namespace():
    return {"__name__": "__main__"}


@pytest.mark.parametrize("index", range(len(fenced("python"))))
def test_readme_python_blocks(index, namespace, tmp_path_factory, monkeypatch):
    block = fenced("python")[index]
    if "stable_baselines3" in block and importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("needs the bench extra (stable_baselines3)")
    monkeypatch.chdir(tmp_path_factory.getbasetemp())  # files the blocks write: a fresh folder
    exec(compile(block, f"README.md python block {index + 1}", "exec"), namespace)


@pytest.mark.slow
def test_readme_shell_lines_in_order(tmp_path):
    bindir = str(Path(sys.executable).parent)
    env = dict(os.environ, PATH=bindir + os.pathsep + os.environ.get("PATH", ""))
    env.pop("MUJOCO_GL", None)  # as a newcomer's shell: the package chooses EGL
    log = []
    for line in shell_lines():
        argv, note = plan(line)
        if argv is None:
            log.append(f"- {line}  [{note}]")
            continue
        t0 = time.perf_counter()
        p = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                           timeout=1800, stdin=subprocess.DEVNULL)
        log.append(f"$ {shlex.join(argv)}  [{note or 'as written'}] -> {p.returncode}, "
                   f"{time.perf_counter() - t0:.1f} s")
        assert p.returncode == 0, (f"README line failed: {line}\nran: {shlex.join(argv)}\n"
                                   f"stdout: {p.stdout[-3000:]}\nstderr: {p.stderr[-3000:]}"
                                   "\n\nso far:\n" + "\n".join(log))
        for path in named_outputs(argv):
            assert (tmp_path / path).exists(), f"{line}: wrote no {path}"
    print("\n".join(log))
