"""A run's configuration (RUN/config.toml) and, in its [provenance] table, the machine and
software stack the run ran on."""

from __future__ import annotations

from ..config import PROVENANCE_TABLE, ConfigError, read_toml, to_toml
from .run_layout import RunError, RunLayout, one_line
from .run_records import Records


class RunConfig:
    def __init__(self, layout: RunLayout, records: Records):
        self.layout = layout
        self.records = records

    def read_saved(self) -> dict:
        """config.toml, checked to be a run configuration (RunError naming the problem)."""
        from ..config import ALGOS

        p = self.layout.config_path
        if not p.exists() and not p.is_symlink():
            raise RunError(f"{self.layout.path}: not a run directory (no config.toml)")
        self.layout.regular(p, "config file", 16 * 2**20)
        try:
            cfg = read_toml(p)
        except ConfigError as e:
            raise RunError(one_line(e)) from None
        # "dqn": the SB3 baseline's runs (dqn.run_dqn), for render and report.
        if cfg.get("algo") not in ALGOS + ("dqn",) or not all(isinstance(cfg.get(k), dict)
                                                   for k in ("env", "agent", "train")):
            raise RunError(f"{p}: not a run configuration (needs algo = one of "
                           f"{', '.join(ALGOS + ('dqn',))} and tables [env], [agent], [train])")
        return cfg

    def is_run(self) -> bool:
        """A directory whose config.toml is a run configuration (not any config.toml)."""
        try:
            cfg = self.read_saved()
        except (RunError, ConfigError):
            return False
        return isinstance(cfg, dict)

    def write_new(self, cfg: dict) -> None:
        """The first file of a new run: its configuration and the [provenance] record of
        this machine (the records start afresh with it)."""
        text = to_toml({**cfg, PROVENANCE_TABLE: _provenance()})
        self.records.land([(self.layout.config_path, text.encode("utf-8"), None, True)],
                          new=True)

    def load_provenance(self) -> dict:
        """The machine and stack recorded at creation ({} for runs made before it was)."""
        doc = self.read_saved()
        self.records.verify(self.layout.config_path)
        p = doc.get(PROVENANCE_TABLE)
        return dict(p) if isinstance(p, dict) else {}

    def note_provenance(self, key: str, value: str) -> None:
        """Add one line to the [provenance] record (e.g. a resume on another stack)."""
        doc = self.read_saved()
        self.records.verify(self.layout.config_path)
        prov = doc.setdefault(PROVENANCE_TABLE, {})
        if isinstance(prov, dict):
            prov[key] = str(value)
            self.records.put(self.layout.config_path, to_toml(doc).encode("utf-8"))

    def load(self) -> dict:
        """The run's configuration (without the [provenance] record), completed with
        today's defaults and validated."""
        from ..config import merge, resolve, validate

        lay = self.layout
        if not lay.path.is_dir():
            raise RunError(f"{lay.path}: no such run directory")
        saved = self.read_saved()
        saved.pop(PROVENANCE_TABLE, None)
        if saved["algo"] == "dqn":  # the SB3 baseline's record (dqn.run_dqn): as written
            if lay.checkpoint_path.exists() or lay.checkpoint_path.is_symlink():
                raise RunError(f"{lay.config_path}: says algo dqn, but the run holds a "
                               f"checkpoint (DQN records have none): not a consistent run")
            self.records.verify(lay.config_path)
            return saved
        try:
            cfg = merge(resolve(saved["algo"]), {k: v for k, v in saved.items() if k != "algo"},
                        str(lay.config_path))
            validate(cfg)
        except ConfigError as e:
            msg = one_line(e)
            if not msg.startswith(str(lay.config_path)):
                msg = f"{lay.config_path}: {msg}"
            raise RunError(msg) from None
        self.records.verify(lay.config_path)
        return cfg


def _provenance() -> dict:
    from .provenance import collect

    return collect()
