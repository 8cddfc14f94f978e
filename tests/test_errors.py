"""One base for every user error (qoselm_mj.errors.QoselmError): the command line prints
any of them as one line and exits 2, so a new error class needs no list in cli.py.

The package is walked (every module's source read with ast) for exception classes: each
derives from QoselmError unless it is one of the internal ones named below, with why.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import qoselm_mj
from qoselm_mj import cli
from qoselm_mj.errors import QoselmError

PKG = Path(qoselm_mj.__file__).parent
# Exceptions the package raises and handles itself: never a user's error message.
INTERNAL = {
    "qoselm_mj.learn.elm.NumericalBreakdown": "OS-ELM's 1 + h'Ph <= 0; oselm.py recovers",
    "qoselm_mj.experiments.executor.SweepError": "carries a sweep's failures and results; "
                                                 "runs.py and reproduce.py report them",
    "qoselm_mj.experiments.transfer.InstallError": "a run's copy that cannot be put back; "
                                                   "the executor records it as a failure",
    "qoselm_mj.experiments.dqn.DQNUnavailable": "torch or SB3 missing; the callers skip the "
                                                "DQN rows with a note",
    "qoselm_mj.media.viewer._Stop": "ends the viewer's loop",
}


def _exception_classes():
    """{dotted name: class} of every class defined in the package that is an exception."""
    found = {}
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).with_suffix("")
        module = ".".join(p for p in rel.parts if p != "__init__")
        names = [n.name for n in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                 if isinstance(n, ast.ClassDef)]
        if not names:
            continue
        mod = importlib.import_module(module)
        for name in names:
            cls = getattr(mod, name, None)
            if isinstance(cls, type) and issubclass(cls, BaseException) \
                    and cls.__module__ == module:
                found[f"{module}.{name}"] = cls
    return found


CLASSES = _exception_classes()
USER = sorted(n for n, c in CLASSES.items() if issubclass(c, QoselmError))


def test_every_exception_class_of_the_package_is_a_user_error_or_named_internal():
    assert len(USER) >= 15 and "qoselm_mj.cli.UsageError" in USER
    loose = sorted(n for n, c in CLASSES.items()
                   if not issubclass(c, QoselmError) and n not in INTERNAL)
    assert loose == [], "derive these from qoselm_mj.errors.QoselmError or add to INTERNAL"
    assert sorted(set(INTERNAL) - set(CLASSES)) == []  # INTERNAL names existing classes
    assert not any(issubclass(CLASSES[n], QoselmError) for n in INTERNAL)


def test_user_errors_keep_their_builtin_kind():
    """`except ValueError` (or OSError, RuntimeError) still catches them."""
    from qoselm_mj.config import ConfigError
    from qoselm_mj.fileio import OutputError
    from qoselm_mj.media.gl import RenderError

    assert issubclass(ConfigError, ValueError) and issubclass(OutputError, OSError)
    assert issubclass(RenderError, RuntimeError)
    assert str(OutputError("out.mp4: is a directory")) == "out.mp4: is a directory"


class _NewError(QoselmError):
    """A class no module lists anywhere: caught through the base alone."""


@pytest.mark.parametrize("name", USER + ["tests._NewError"])
def test_any_user_error_raised_in_a_command_is_one_line_and_exit_2(name, monkeypatch,
                                                                      capsys):
    cls = _NewError if name == "tests._NewError" else CLASSES[name]

    def broken():
        raise cls("paper_fig7.xml: line 3:\n   a bad   thing")

    monkeypatch.setattr("qoselm_mj.world.scenario.shipped_scenarios", broken)
    assert cli.main(["list"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "qoselm-mj: error: paper_fig7.xml: line 3: a bad thing\n"


def test_an_error_that_is_not_a_user_error_is_not_hidden(monkeypatch):
    def broken():
        raise KeyError("a bug")

    monkeypatch.setattr("qoselm_mj.world.scenario.shipped_scenarios", broken)
    with pytest.raises(KeyError):
        cli.main(["list"])
