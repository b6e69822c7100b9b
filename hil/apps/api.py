"""A small Python API over ``hil run``: start a two-process run and read its result
without the command line.

``run({"robot": "demo2", "duration": 0.5})`` validates the configuration in this process
first (:func:`hil.core.config.preflight`: a bad name raises before any child starts),
runs the drive emulator and the controller (:func:`hil.apps.run.launch`), and returns a
:class:`RunResult` with the typed reports of :mod:`hil.core.reports`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.apps.run import launch
from hil.core import config as hcfg
from hil.core.reports import ControllerResult, EmulatorReport

__all__ = ["RunResult", "run"]


@dataclass(frozen=True)
class RunResult:
    """What one run left: its exit status (0 ok, 3 fault-stop, other: a process failed,
    ``message`` says why), its folder, the resolved configuration, the controller's and
    the drives' reports (None when that process never wrote one) and the recording."""

    status: int
    run_dir: Path
    config: hcfg.RunConfig
    result: ControllerResult | None
    drives: EmulatorReport | None
    message: str

    @property
    def ok(self) -> bool:
        return self.status == 0

    @property
    def recording(self) -> Path | None:
        """``run_dir/run.mcap`` when the run was recorded and the file is there."""
        path = self.run_dir / "run.mcap"
        return path if path.exists() else None


def run(
    config: hcfg.RunConfig | Mapping[str, Any] | None = None,
    out: str | Path = "runs",
    timeout: float | None = None,
) -> RunResult:
    """Run ``config`` (a :class:`~hil.core.config.RunConfig`, or a mapping of its fields
    over the defaults) with its files in ``out/<run_id>``.

    Raises :class:`hil.core.validate.ValidationError` (field, value, what is allowed) for
    a configuration that cannot run, before any process starts."""
    if config is None:
        cfg = hcfg.RunConfig()
    elif isinstance(config, hcfg.RunConfig):
        cfg = hcfg.validate(config)
    else:
        cfg = hcfg.from_mapping(dict(config))
    hcfg.preflight(cfg)
    o = launch(cfg, Path(out) / cfg.run_id, timeout=timeout)
    return RunResult(o.status, o.run_dir, o.config, o.result, o.drives, o.message)
