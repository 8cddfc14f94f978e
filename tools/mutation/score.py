"""The mutation score of tools/mutation/run, from mutmut's results under mutants/.

    python tools/mutation/score.py [PATTERN...]

A mutant counts as caught when a test failed (or ran out of time) on it.  A surviving
mutant listed in equivalent.md (beside this file: "- `NAME`: why it computes the same")
is left out of the score.  Every other survivor, and every mutant no test of the
selection calls, is printed; the exit status is 1 if there is any.
"""

from __future__ import annotations

import fnmatch
import json
import re
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EQUIVALENT = Path(__file__).with_name("equivalent.md")
CAUGHT = {1, 3, 24, -24, 152, 255, 36}  # a failing test, pytest's internal error, timeouts
SURVIVED, NO_TESTS = {0}, {5, 33}


def equivalent() -> dict[str, str]:
    """{mutant name: why it is equivalent} from equivalent.md's list lines."""
    out = {}
    for line in EQUIVALENT.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^- `([^`]+)`: (.+)$", line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def results(patterns) -> dict[str, dict[str, int | None]]:
    """{module file: {mutant name: mutmut's exit code}} for the mutants the patterns name."""
    out = {}
    for meta in sorted((ROOT / "mutants").rglob("*.py.meta")):
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        if patterns:
            codes = {k: v for k, v in codes.items()
                     if any(fnmatch.fnmatch(k, p) for p in patterns)}
        if codes:
            out[str(meta.relative_to(ROOT / "mutants"))[:-len(".meta")]] = codes
    return out


def main(patterns) -> int:
    same = equivalent()
    bad = []
    total = Counter()
    for path, codes in results(patterns).items():
        c = Counter()
        for name, code in codes.items():
            if code in CAUGHT:
                c["caught"] += 1
            elif code in SURVIVED and name in same:
                c["equivalent"] += 1
            elif code in SURVIVED:
                c["survived"] += 1
                bad.append(f"survived  {name}")
            elif code in NO_TESTS:
                c["no test"] += 1
                bad.append(f"no test   {name}")
            elif code is None:
                c["not run"] += 1
            else:
                c["other"] += 1
                bad.append(f"exit {code:<5} {name}")
        total += c
        print(f"{path:36s} {_line(c)}")
    print(f"{'all':36s} {_line(total)}")
    for line in bad:
        print(line)
    stale = sorted(set(same) - {n for codes in results([]).values() for n in codes})
    for name in stale:
        print(f"equivalent.md names no mutant of this code: {name}")
    return 1 if bad or stale else 0


def _line(c: Counter) -> str:
    judged = c["caught"] + c["survived"] + c["no test"] + c["other"]
    score = f"{100 * c['caught'] / judged:5.1f} %" if judged else "   -  "
    parts = ", ".join(f"{c[k]} {k}" for k in ("caught", "survived", "equivalent", "no test",
                                              "other", "not run") if c[k])
    return f"score {score} ({parts})"


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
