"""``hil calibrate``: fit at most five physical plant parameters to the published nominal errors.

The fit is honest by construction: its only targets are the published nominal RMSE_q of
each robot's controllers (:data:`TARGETS`), its only unknowns the ``[plant]`` preset fields
of :data:`PARAMETERS`, each inside bounds a real leg could have (the reason is beside each
bound). Payloads, the inertia change, the high-dynamics paths and the helicoids are never
seen by the fit: they are the validation, run afterwards with the calibrated preset
(``hil study --robot mistral_calibrated``).

Each evaluation runs the robot's nominal scenario once per controller in the one-process
harness (:mod:`hil.apps.study_inprocess`, the encoder read as the drive reads it: counts and
their difference over the period as the velocity), on the compiled plant, for
``--duration`` seconds; the objective is the mean squared log ratio of RMSE_q to its target,
so 25 % too high and 25 % too low weigh alike. ``scipy.optimize.minimize`` (bounded
Nelder–Mead in coordinates scaled to [0, 1]) runs for at most ``--budget`` evaluations.

The result is ``hil/presets/<robot>_calibrated.toml`` (the base preset with the fitted
values and a provenance header) and ``<robot>_calibrated.provenance.json`` beside it
(targets, fitted values, bounds, residuals, date, command). Plant model: docs/design.md §2.1;
controllers: §3; metrics: §6.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import logging
import math
import re
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
from tqdm import tqdm

from controller_rt.controllers.common import NominalModel
from drive_emulator.plants.hexapod import HexapodPlant
from hil.apps import study_inprocess as si
from hil.core.robots.hexapod.params import CALIBRATED_SUFFIX, load_hexapod_preset
from hil.core.scenarios import to_body
from hil.presets import PRESET_DIR

log = logging.getLogger(__name__)

# Published nominal RMSE_q (µm) per robot and controller: the only training targets.
TARGETS: dict[str, dict[str, float]] = {
    "mistral": {"smc": 56.45, "ffsmc": 24.75, "afbsmc": 22.92},
    "foehn": {"mrac": 116.4, "smc": 58.5, "ffpd": 49.4, "ffmrac": 42.3},
}


@dataclass(frozen=True)
class Bound:
    """A fitted ``[plant]`` field, its physically plausible range and why."""

    name: str
    low: float
    high: float
    unit: str
    reason: str
    start: float | None = None  # where the fit starts if not at the preset's value

    def start_from(self, preset_value: float) -> float:
        return preset_value if self.start is None else self.start


PARAMETERS: tuple[Bound, ...] = (
    Bound(
        "leg_mass",
        5.0,
        40.0,
        "kg",
        "electric ball-screw legs of a 1000 kg / 500 kg hexapod: motor, screw and tube "
        "weigh more than a bare 5 kg rod and less than 40 kg (half the platform)",
    ),
    Bound(
        "leg_mass_platform_fraction",
        0.1,
        0.5,
        "",
        "the motor sits at the base joint, so at most half of the leg's mass is carried "
        "at the platform joint; at least the rod end and nut (10 %)",
    ),
    Bound(
        "friction_error",
        0.0,
        0.3,
        "",
        "per-leg spread of the identified friction: the identification gives ±10 %, "
        "three times that covers temperature and lubrication drift",
    ),
    Bound(
        "stiction_ratio",
        1.0,
        2.0,
        "",
        "static/Coulomb friction of greased ball screws and joints: 1 (no Stribeck "
        "peak) to 2 (a dry start)",
    ),
    Bound(
        "transport_delay",
        0.0,
        1.0,
        "cycles",
        "latency between the SYNC a torque command is latched at and the current loop "
        "seeing it, beyond the structural one cycle (docs/design.md §2.4): the drive's "
        "RPDO processing, setpoint interpolation and PWM update take between nothing "
        "and one more servo cycle",
        start=0.3,  # the preset's 0 is the effect switched off, not an estimate
    ),
)
PARAMETER_NAMES = tuple(b.name for b in PARAMETERS)
FAIL_PENALTY = 25.0  # objective of a diverged or fault-stopped evaluation: (ln 148)²


def nominal_scenario(robot: str) -> str:
    return f"{robot}_nominal"


def _to_x(values: Sequence[float]) -> np.ndarray:
    return np.array(
        [(v - b.low) / (b.high - b.low) for v, b in zip(values, PARAMETERS, strict=True)]
    )


def _from_x(x: np.ndarray) -> dict[str, float]:
    out = {}
    for xi, b in zip(np.clip(x, 0.0, 1.0), PARAMETERS, strict=True):
        out[b.name] = float(b.low + xi * (b.high - b.low))
    return out


@dataclass
class Evaluation:
    values: dict[str, float]
    rmse_um: dict[str, float]
    objective: float


class NominalFit:
    """The objective: one nominal run per controller with the plant fields replaced."""

    def __init__(self, robot: str, duration: float, controllers: Sequence[str] | None = None):
        if robot not in TARGETS:
            raise ValueError(f"robot {robot!r} cannot be calibrated; allowed: {', '.join(TARGETS)}")
        self.robot = robot
        self.targets = {c: TARGETS[robot][c] for c in (controllers or TARGETS[robot])}
        self.case = si.build_case(nominal_scenario(robot), duration)
        self.params = load_hexapod_preset(robot)
        self.nominal = NominalModel(self.case.model)
        self.history: list[Evaluation] = []

    def run(self, values: dict[str, float]) -> Evaluation:
        fields: dict[str, Any] = dict(values)
        effects = dataclasses.replace(self.params.plant, **fields)
        payloads = [to_body(b) for b in self.case.scenario.payloads_at(0.0)]
        case = dataclasses.replace(
            self.case,
            plant=HexapodPlant(self.params, payloads, effects=effects, backend="compiled"),
        )
        rmse: dict[str, float] = {}
        terms = []
        for c, target in self.targets.items():
            res, _ = si.run_case(case, c, self.nominal, quantize=True, cartesian=False)
            rmse[c] = res.rmse_q_um
            ok = res.stable and math.isfinite(res.rmse_q_um) and res.rmse_q_um > 0
            terms.append(math.log(res.rmse_q_um / target) ** 2 if ok else FAIL_PENALTY)
        ev = Evaluation(dict(values), rmse, float(np.mean(terms)))
        self.history.append(ev)
        return ev


class BudgetExhaustedError(Exception):
    """Raised inside the objective once the evaluation budget is spent."""


def fit(
    robot: str,
    budget: int,
    duration: float,
    progress: bool = True,
    controllers: Sequence[str] | None = None,
) -> tuple[NominalFit, Evaluation, Evaluation]:
    """Run the bounded fit; returns (the objective, the start, the best evaluation)."""
    if budget < 1:
        raise ValueError(f"--budget must be at least 1 evaluation, got {budget}")
    obj = NominalFit(robot, duration, controllers)
    start_values = [b.start_from(float(getattr(obj.params.plant, b.name))) for b in PARAMETERS]
    for v, b in zip(start_values, PARAMETERS, strict=True):
        if not b.low <= v <= b.high:
            raise ValueError(f"{robot} preset plant.{b.name} = {v} is outside [{b.low}, {b.high}]")
    bar = tqdm(
        total=budget, desc=f"calibrate {robot}", unit="eval", disable=not progress, file=sys.stderr
    )

    def f(x: np.ndarray) -> float:
        if len(obj.history) >= budget:
            raise BudgetExhaustedError
        ev = obj.run(_from_x(x))
        bar.update(1)
        best = min(e.objective for e in obj.history)
        bar.set_postfix_str(f"objective {ev.objective:.3f} best {best:.3f}")
        return ev.objective

    x0 = _to_x(start_values)
    try:
        scipy.optimize.minimize(
            f,
            x0,
            method="Nelder-Mead",
            bounds=[(0.0, 1.0)] * len(PARAMETERS),
            options={
                "maxfev": budget,
                "xatol": 1e-3,
                "fatol": 1e-4,
                "initial_simplex": _initial_simplex(x0),
            },
        )
    except BudgetExhaustedError:
        log.info("budget of %d evaluations spent", budget)
    finally:
        bar.close()
    best = min(obj.history, key=lambda e: e.objective)
    return obj, obj.history[0], best


def _initial_simplex(x0: np.ndarray) -> np.ndarray:
    """x0 and one vertex per parameter a quarter of its range away (inward at a bound)."""
    simplex = [x0.copy()]
    for i in range(x0.size):
        v = x0.copy()
        v[i] = v[i] + 0.25 if v[i] + 0.25 <= 1.0 else v[i] - 0.25
        simplex.append(v)
    return np.array(simplex)


def _replace_fields(text: str, values: dict[str, float], name: str) -> str:
    """The base preset text with ``[plant]`` fields and the top-level name replaced."""
    lines = text.splitlines()
    section = ""
    for i, line in enumerate(lines):
        m = re.match(r"^\[([^\]]+)\]", line)
        if m:
            section = m.group(1)
            continue
        m = re.match(r"^(\w+)(\s*=\s*)([^#]*?)(\s*#.*)?$", line)
        if not m:
            continue
        key = m.group(1)
        if section == "" and key == "name":
            lines[i] = f'{key}{m.group(2)}"{name}"{m.group(4) or ""}'
        elif section == "plant" and key in values:
            comment = "  # (calibrated, hil calibrate; see the header)"
            lines[i] = f"{key}{m.group(2)}{values[key]:.6g}{comment}"
    return "\n".join(lines) + "\n"


def write_calibrated(
    obj: NominalFit,
    start: Evaluation,
    best: Evaluation,
    out_dir: Path,
    command: str,
    budget: int,
    duration: float,
) -> tuple[Path, Path]:
    """Write ``<robot>_calibrated.toml`` and its provenance JSON into ``out_dir``."""
    name = f"{obj.robot}{CALIBRATED_SUFFIX}"
    residuals = {
        c: {
            "target_um": t,
            "fitted_um": best.rmse_um[c],
            "error_pct": (best.rmse_um[c] / t - 1.0) * 100.0,
            "start_um": start.rmse_um[c],
        }
        for c, t in obj.targets.items()
    }
    prov = {
        "robot": obj.robot,
        "preset": name,
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": command,
        "targets_um": obj.targets,
        "training_scenario": nominal_scenario(obj.robot),
        "duration_s": duration,
        "budget": budget,
        "evaluations": len(obj.history),
        "start": start.values,
        "fitted": best.values,
        "bounds": {b.name: [b.low, b.high, b.unit, b.reason] for b in PARAMETERS},
        "objective": {"start": start.objective, "fitted": best.objective},
        "residuals": residuals,
        "validation": "never fitted: payloads, inertia change, high dynamics, helicoids",
    }
    head = [
        f"# {name}: {obj.robot} with plant parameters fitted by `hil calibrate`",
        "# (hil/apps/calibrate.py, docs/design.md §2.1). Provenance (also in",
        f"# {name}.provenance.json):",
        f"#   date {prov['date']}; command: {command}",
        f"#   training: {nominal_scenario(obj.robot)} only, {duration:g} s per run, in-process",
        f"#   with encoder quantization, {len(obj.history)} evaluations (budget {budget});",
        "#   objective mean (ln RMSE_q/target)²: "
        f"{start.objective:.4f} at the start, {best.objective:.4f} fitted",
        "#   fitted (bounds):",
    ]
    for b in PARAMETERS:
        head.append(
            f"#     {b.name} = {best.values[b.name]:.6g} {b.unit} (start "
            f"{start.values[b.name]:.6g}; bounds [{b.low:g}, {b.high:g}])"
        )
    head.append("#   residuals, RMSE_q µm: controller target / fitted (error) / start")
    for c, r in residuals.items():
        head.append(
            f"#     {c:7s} {r['target_um']:8.2f} / {r['fitted_um']:8.2f} "
            f"({r['error_pct']:+.1f} %) / {r['start_um']:8.2f}"
        )
    head.append("#   validation scenarios (payloads, inertia, dynamics) were never fitted.")
    base = (PRESET_DIR / f"{obj.robot}.toml").read_text()
    text = "\n".join(head) + "\n" + _replace_fields(base, best.values, name)
    out_dir.mkdir(parents=True, exist_ok=True)
    toml_path = out_dir / f"{name}.toml"
    json_path = out_dir / f"{name}.provenance.json"
    toml_path.write_text(text)
    json_path.write_text(json.dumps(prov, indent=1) + "\n")
    load_hexapod_preset(toml_path)  # the written preset must load
    return toml_path, json_path


def cmd_calibrate(args: argparse.Namespace) -> int:
    status = 0
    for robot in args.robot or list(TARGETS):
        command = (
            f"hil calibrate --robot {robot} --budget {args.budget} --duration {args.duration:g}"
            f" --out-dir {shlex.quote(args.out_dir)}"
        )
        t0 = time.monotonic()
        try:
            obj, start, best = fit(robot, args.budget, args.duration, not args.no_progress)
        except ValueError as exc:
            print(f"hil calibrate: {exc}", file=sys.stderr)
            return 2
        toml_path, json_path = write_calibrated(
            obj, start, best, Path(args.out_dir), command, args.budget, args.duration
        )
        print(
            f"{robot}: {len(obj.history)} evaluations in {time.monotonic() - t0:.0f} s, "
            f"objective {start.objective:.4f} → {best.objective:.4f}"
        )
        for b in PARAMETERS:
            print(
                f"  {b.name:28s} {start.values[b.name]:10.4g} → {best.values[b.name]:10.4g} "
                f"{b.unit:3s} [{b.low:g}, {b.high:g}]"
            )
        for c, t in obj.targets.items():
            r = best.rmse_um[c]
            print(f"  {c:7s} RMSE_q {r:8.2f} µm, target {t:7.2f} ({(r / t - 1) * 100:+.1f} %)")
            if not abs(r / t - 1.0) <= 0.25:
                status = 1
        print(f"  wrote {toml_path} and {json_path}")
    return status


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "calibrate",
        help="fit up to five plant parameters to the published nominal RMSE_q",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--robot",
        action="append",
        choices=list(TARGETS),
        help="mistral and/or foehn (default both)",
    )
    p.add_argument(
        "--budget", type=int, default=40, help="objective evaluations per robot (default 40)"
    )
    p.add_argument(
        "--duration",
        type=float,
        default=10.0,
        help="seconds of the nominal scenario per run (default 10)",
    )
    p.add_argument(
        "--out-dir",
        default=str(PRESET_DIR),
        help="where the calibrated preset goes (default hil/presets)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_calibrate)
