"""The package's folders are its layers: world -> learn -> training -> media -> experiments
-> studio.

A module imports only from its own layer, the layers before it and the ground modules
(config, statefile, fileio, argtypes, errors); the ground imports no layer.  The entry points
(cli, __init__, __main__ and the public `qoselm_mj.gym` name) may import anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

import qoselm_mj

PKG = Path(qoselm_mj.__file__).parent
LAYERS = ("world", "learn", "training", "media", "experiments", "studio")
GROUND = ("config", "statefile", "fileio", "argtypes", "errors")
ENTRY = ("cli", "__init__", "__main__", "gym")
# config's [env] section is the world's options table (world.options), its [agent]
# section the learners' (learn.options) and its [train] section the training loop's
# (training.options): three leaves, they import nothing of the package at import time but
# world.options (test_the_options_are_leaves).  What the settings name that
# the layers define (action sets, activations, the physics step) they read when they check
# a value; config itself imports nothing else of the layers.
CALL_TIME_EXCEPTIONS: set = set()
IMPORT_TIME_EXCEPTIONS = {("config", "world.options"), ("config", "learn.options"),
                          ("config", "training.options")}


def _imports(path: Path):
    """(module imported, at top level?) for every qoselm_mj import of one file."""
    rel = path.relative_to(PKG).with_suffix("")
    parts = list(rel.parts)
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    tree = ast.parse(path.read_text())
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = ".".join([*base, *([node.module] if node.module else [])])
                names = [target] if node.module else [f"{target}.{a.name}".strip(".")
                                                       for a in node.names]
            elif node.module and node.module.startswith("qoselm_mj"):
                names = [node.module.removeprefix("qoselm_mj").strip(".")]
            else:
                continue
        elif isinstance(node, ast.Import):
            names = [a.name.removeprefix("qoselm_mj").strip(".") for a in node.names
                     if a.name.startswith("qoselm_mj")]
        else:
            continue
        for n in names:
            yield n, id(node) in top


def _rank(module: str):
    head = module.split(".")[0]
    if head in LAYERS:
        return LAYERS.index(head)
    if head in GROUND:
        return -1
    return None  # an entry point, or the package itself


def test_no_module_imports_a_later_layer():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("")
        me = ".".join(p for p in rel.parts if p != "__init__")
        if me.split(".")[0] in ENTRY or me == "":
            continue
        mine = _rank(me)
        for target, at_top in _imports(path):
            theirs = _rank(target)
            if theirs is None:
                if target not in ("", "__version__"):
                    bad.append(f"{me} imports the entry point {target}")
                continue
            key = (me, ".".join(target.split(".")[:2]))
            if theirs > mine and not (not at_top and key in CALL_TIME_EXCEPTIONS) \
                    and key not in IMPORT_TIME_EXCEPTIONS:
                bad.append(f"{me} imports {target}")
    assert bad == []


def test_the_options_are_leaves():
    at_import = [t for t, at_top in _imports(PKG / "world" / "options.py") if at_top]
    assert at_import == []
    at_import = [t for t, at_top in _imports(PKG / "learn" / "options.py") if at_top]
    assert at_import == ["world.options"]
    assert list(_imports(PKG / "learn" / "__init__.py")) == []  # config loads it first
    at_import = [t for t, at_top in _imports(PKG / "training" / "options.py") if at_top]
    assert at_import == ["world.options"]
    assert list(_imports(PKG / "training" / "__init__.py")) == []


def test_every_module_lives_in_a_layer_or_is_ground_or_an_entry_point():
    loose = [p.stem for p in PKG.glob("*.py") if p.stem not in GROUND + ENTRY]
    assert loose == []
    assert sorted(p.name for p in PKG.iterdir() if p.is_dir() and p.name != "__pycache__"
                  ) == sorted(LAYERS)
