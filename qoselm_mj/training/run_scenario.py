"""A run's own copy of its scenario (RUN/scenario.xml, MJCF with includes inlined), its
record (RUN/scenario.json: name, source, sha256 of the copy) and the arenas of a
random-arena run (RUN/arenas/NNNNNN.xml, their sha256 in scenario.json)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from .run_layout import RunError, RunLayout, one_line
from .run_records import Records


class RunScenario:
    def __init__(self, layout: RunLayout, records: Records):
        self.layout = layout
        self.records = records

    def keep(self, source, read_from=None):
        """Copy the scenario `source` (a shipped name or a file) into the run, with its
        sha256; return the copy, loaded.  The copy must load to the same arena.
        read_from: where to read it (a worker's copy of `source`, which is what is
        recorded)."""
        from ..world.scenario import ScenarioError, load_scenario, self_contained_text

        lay = self.layout
        reads = source if read_from is None else read_from
        original = load_scenario(reads)
        data = self_contained_text(reads)
        name = original.name
        try:
            info = {"name": name, "source": str(source),
                    "source_sha256": hashlib.sha256(original.path.read_bytes()).hexdigest(),
                    "sha256": hashlib.sha256(data).hexdigest(), "arenas": {}}
            with self.records.recording():
                self.records.put(lay.scenario_path, data)
                self.records.put(lay.scenario_info_path, _json_bytes(info))
        except OSError as e:
            raise RunError(f"{lay.path}: cannot keep a copy of the scenario: "
                           f"{e.strerror or e}") from None
        try:
            copy = load_scenario(lay.scenario_path, name=name)
        except ScenarioError as e:
            raise RunError(f"{source}: cannot keep a self-contained copy in the run: "
                           f"{one_line(e)}") from None
        if (copy.boxes, copy.bounds, copy.start, copy.goal, copy.goal_radius) != \
                (original.boxes, original.bounds, original.start, original.goal,
                 original.goal_radius):
            raise RunError(f"{source}: its self-contained copy loads to another arena; "
                           f"inline its <include>s by hand")
        return copy

    def info(self) -> dict | None:
        """scenario.json (None for a run made before runs kept their scenario)."""
        p = self.layout.scenario_info_path
        if not self.layout.present(p):
            return None
        info, text = self.layout.read_json(p, "scenario record", 16 * 2**20)
        ok = (isinstance(info, dict) and isinstance(info.get("name"), str)
              and isinstance(info.get("sha256"), str) and isinstance(info.get("arenas", {}), dict)
              and all(isinstance(k, str) and isinstance(v, str)
                      for k, v in info.get("arenas", {}).items()))
        if not ok:
            raise RunError(f"{p}: damaged: expected name, sha256 and arenas")
        self.records.verify(p, text.encode("utf-8"))
        return info

    def load(self, fallback=None):
        """The run's copy of its scenario, after checking its sha256.  A run from before
        runs kept their scenario loads `fallback` (its config's scenario) instead."""
        from ..world.scenario import ScenarioError, load_scenario

        lay = self.layout
        info = self.info()
        if info is None:
            if fallback is None:
                raise RunError(f"{lay.path}: no scenario.xml")
            return load_scenario(fallback)
        self._check_digest(lay.scenario_path, info["sha256"], "scenario copy")
        try:
            return load_scenario(lay.scenario_path, name=info["name"])
        except ScenarioError as e:
            raise RunError(f"{lay.scenario_path}: the run's scenario copy is unusable: "
                           f"{one_line(e)}") from None

    def record_arena(self, episode: int, text: str) -> None:
        """Write RUN/arenas/NNNNNN.xml and record its sha256 in scenario.json."""
        lay = self.layout
        p = lay.arena_path(episode)
        lay.folder(lay.arenas_dir)
        info = self.info() or {"name": None, "sha256": "", "arenas": {}}
        info.setdefault("arenas", {})[p.name] = hashlib.sha256(text.encode()).hexdigest()
        with self.records.recording():
            self.records.put(p, text.encode("utf-8"))
            self.records.put(lay.scenario_info_path, _json_bytes(info))

    def arena_digest(self, episode: int) -> str | None:
        info = self.info()
        return None if info is None else info.get("arenas", {}).get(f"{episode:06d}.xml")

    def load_arena(self, episode: int):
        """The arena of a random-arena run's episode (checked against its sha256)."""
        from ..world.scenario import ScenarioError, load_scenario

        p = self.layout.arena_path(episode)
        want = self.arena_digest(episode)
        if want is not None:
            self._check_digest(p, want, "arena")
        else:
            self.layout.regular(p, "arena", 64 * 2**20)
        try:
            return load_scenario(p)
        except ScenarioError as e:
            raise RunError(f"{p}: unusable arena: {one_line(e)}") from None

    def _check_digest(self, p: Path, want: str, what: str) -> None:
        self.layout.regular(p, what, 64 * 2**20)
        try:
            got = hashlib.sha256(p.read_bytes()).hexdigest()
        except OSError as e:
            raise RunError(f"{p}: cannot read: {e.strerror or e}") from None
        if got != want:
            raise RunError(f"{p}: changed since the run wrote it (sha256 {got[:12]}..., "
                           f"recorded {want[:12]}...); the run's files are not to be edited")


def _json_bytes(info: dict) -> bytes:
    return (json.dumps(info, indent=2) + "\n").encode("utf-8")
