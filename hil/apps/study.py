"""``hil study``: a matrix of scenarios × controllers, each a real two-process run.

Every case is a lockstep ``hil run`` (drive emulator and controller as two processes
on their own CAN bus), run in parallel worker threads that each supervise their pair
of processes, with a progress bar. Afterwards the joint errors come from the recorded
samples; the Cartesian errors from the measured joints through forward kinematics
(warm-started, as on the hardware), and beside them the true-pose error the emulator
alone can give. Tables in the published form per scenario: RMSE_q (µm), RMSE_t (µm),
RMSE_r (mdeg), the true-pose RMSE_t, peak torque, energy, and the improvement of each
controller over each baseline, written as CSV and JSON too.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hil.apps.run import launch
from hil.core import config as hcfg
from hil.core.metrics import (
    improvement,
    rmse_joint,
    rmse_rotation,
    rmse_translation,
    valid_span,
)
from hil.core.reports import load_result
from hil.core.scenarios import resolve_scenario, scenario_names
from hil.core.validate import ValidationError, int_in, number

PUBLISHED = {  # controllers of each robot's published table, proposed first
    "mistral": ("afbsmc", "ffsmc", "smc"),
    "foehn": ("ffmrac", "ffpd", "smc", "mrac"),
}


@dataclass
class CaseRow:
    robot: str
    scenario: str
    controller: str
    status: int
    cycles: int
    rmse_q_um: float
    rmse_t_um: float
    rmse_r_mdeg: float
    true_rmse_t_um: float
    true_rmse_r_mdeg: float
    peak_torque: float
    energy: float
    wall_s: float
    note: str


def _case_row(
    robot: str, scenario: str, controller: str, run_dir: Path, status: int, msg: str
) -> CaseRow:
    nan = math.nan
    r = load_result(run_dir / "result.json")
    if r is None:
        return CaseRow(robot, scenario, controller, status, 0, *(nan,) * 7, 0.0, msg[-200:])
    # the hexapod model loads slowly: not for `hil study --help` or a refused argument
    from hil.core.robots.hexapod.dynamics import HexapodModel
    from hil.core.robots.hexapod.kinematics import SingularPoseError
    from hil.core.robots.hexapod.params import load_hexapod_preset

    s = np.load(run_dir / "samples.npz")
    # only valid cycles (hil.core.metrics.valid_span), as in the run's own report
    first, end = valid_span(s["statusword"], None if r.trip is None else r.trip.cycle)
    q, q_d = s["q"][first:end], s["q_d"][first:end]
    rt = rr = trt = trr = nan
    note = "" if status == 0 else (msg.splitlines() or [f"exit {status}"])[-1][-200:]
    if r.trip is not None:
        note = "FAULT-STOP " + r.trip.message
    if "pose_d" in s and status == 0:
        model = HexapodModel(load_hexapod_preset(robot))
        pose_d = s["pose_d"][first:end]
        try:
            pe = pose_d - model.fk_series(q, pose_d[0])
            rt, rr = rmse_translation(pe) * 1e6, math.degrees(rmse_rotation(pe)) * 1e3
        except SingularPoseError as exc:
            note = f"FK failed: {exc}"
        truth = run_dir / "truth.npz"
        if truth.exists():
            t = np.load(truth)
            e0 = r.enable_cycles + first
            true_pose = t["pose"][e0 : e0 + q.shape[0]]
            te = pose_d[: true_pose.shape[0]] - true_pose
            trt, trr = rmse_translation(te) * 1e6, math.degrees(rmse_rotation(te)) * 1e3
    return CaseRow(
        robot,
        scenario,
        controller,
        status,
        r.cycles,
        rmse_joint(q_d - q) * 1e6,
        rt,
        rr,
        trt,
        trr,
        float(r.peak_torque),
        float(r.energy),
        float(r.wall_s),
        note,
    )


def run_matrix(
    robot: str,
    scenarios: list[str],
    controllers: list[str],
    duration: float | None,
    out: Path,
    workers: int = 2,
    seed: int = 0,
    progress: bool = True,
) -> list[CaseRow]:
    """Run every (scenario, controller) pair; rows in matrix order."""
    cases = [(sc, c) for sc in scenarios for c in controllers]
    rows: dict[tuple[str, str], CaseRow] = {}

    def one(sc: str, ctl: str) -> CaseRow:
        full = resolve_scenario(robot, sc)
        d = full.duration if not duration else min(duration, full.duration)
        cfg = hcfg.from_mapping(
            {
                "robot": robot,
                "controller": ctl,
                "scenario": full.name,
                "duration": d,
                "seed": seed,
                "run_id": f"{full.name}-{ctl}",
            }
        )
        run_dir = out / cfg.run_id
        res = launch(cfg, run_dir)
        return _case_row(robot, full.name, ctl, run_dir, res.status, res.message)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(one, sc, c): (sc, c) for sc, c in cases}
        bar = tqdm(
            total=len(cases),
            desc=f"study {robot}",
            unit="run",
            disable=not progress,
            file=sys.stderr,
        )
        for fut in as_completed(futures):
            sc, c = futures[fut]
            rows[(sc, c)] = fut.result()
            bar.set_postfix_str(f"{sc}/{c}")
            bar.update(1)
        bar.close()
    return [rows[k] for k in cases]


def format_tables(rows: list[CaseRow]) -> str:
    out = []
    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    for sc in scenarios:
        rs = [r for r in rows if r.scenario == sc]
        out.append(f"\n{sc} ({rs[0].cycles} cycles)")
        out.append(
            f"{'controller':<10} {'RMSE_q µm':>10} {'RMSE_t µm':>10} {'RMSE_r mdeg':>11} "
            f"{'true RMSE_t':>11} {'peak N·m':>9} {'energy J':>9}  note"
        )
        for r in rs:
            out.append(
                f"{r.controller:<10} {r.rmse_q_um:>10.2f} {r.rmse_t_um:>10.2f} "
                f"{r.rmse_r_mdeg:>11.3f} {r.true_rmse_t_um:>11.2f} {r.peak_torque:>9.3f} "
                f"{r.energy:>9.2f}  {r.note}"
            )
        ok = [r for r in rs if r.status == 0 and math.isfinite(r.rmse_q_um)]
        if len(ok) > 1:
            best = ok[0]
            for base in ok[1:]:
                out.append(
                    f"  improvement of {best.controller} over {base.controller}: "
                    f"RMSE_q {improvement(best.rmse_q_um, base.rmse_q_um):+.1f} %, "
                    f"RMSE_t {improvement(best.rmse_t_um, base.rmse_t_um):+.1f} %, "
                    f"RMSE_r {improvement(best.rmse_r_mdeg, base.rmse_r_mdeg):+.1f} %"
                )
        ranking = " < ".join(r.controller for r in sorted(ok, key=lambda r: r.rmse_q_um))
        out.append(f"  ranking by RMSE_q: {ranking}")
    return "\n".join(out)


def _names(items: list[str] | None) -> list[str]:
    """A repeatable option whose values may also be comma-separated, in order, once each."""
    return list(
        dict.fromkeys(n.strip() for item in items or [] for n in item.split(",") if n.strip())
    )


def plan(args: argparse.Namespace) -> list[tuple[str, list[str], list[str]]]:
    """(robot, scenarios, controllers) per robot, every name checked before any run
    starts (:func:`hil.core.config.preflight`); raises :class:`ValidationError`."""
    number("hil study", "--duration", args.duration, 0.0)
    int_in("hil study", "--workers", args.workers, 1)
    out = []
    for robot in _names(args.robot) or list(PUBLISHED):
        if robot not in PUBLISHED:
            raise ValidationError("hil study", "--robot", robot, f"one of {', '.join(PUBLISHED)}")
        allowed_sc = hcfg.allowed_scenarios(robot)
        scenarios = []
        for sc in _names(args.scenario):
            if sc.removeprefix(f"{robot}_") not in allowed_sc:
                raise ValidationError(
                    "hil study", "--scenario", sc, f"one of {', '.join(allowed_sc)} for {robot}"
                )
            scenarios.append(resolve_scenario(robot, sc).name)
        controllers = _names(args.controller) or list(PUBLISHED[robot])
        allowed_ctl = hcfg.allowed_controllers(robot)
        for c in controllers:
            if c not in allowed_ctl:
                raise ValidationError(
                    "hil study", "--controller", c, f"one of {', '.join(allowed_ctl)}"
                )
        hcfg.preflight(
            hcfg.from_mapping({"robot": robot, "controller": controllers[0], "seed": args.seed})
        )
        out.append((robot, scenarios or scenario_names(robot), controllers))
    return out


def cmd_study(args: argparse.Namespace) -> int:
    try:
        matrix = plan(args)
    except ValidationError as exc:
        print(f"hil study: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    all_rows: list[CaseRow] = []
    for robot, scenarios, controllers in matrix:
        all_rows += run_matrix(
            robot, scenarios, controllers, args.duration, out, args.workers, args.seed
        )
    print(format_tables(all_rows))
    with open(out / "study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(asdict(all_rows[0])))
        w.writeheader()
        for r in all_rows:
            w.writerow(asdict(r))
    (out / "study.json").write_text(json.dumps([asdict(r) for r in all_rows], indent=1))
    print(f"\ntables written to {out / 'study.csv'} and {out / 'study.json'}")
    return 0 if all(r.status == 0 for r in all_rows) else 1


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "study",
        help="run scenarios x controllers as two-process lockstep runs and tabulate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--robot",
        action="append",
        help=f"robots, repeated or comma-separated: {', '.join(PUBLISHED)} (default all)",
    )
    p.add_argument(
        "--scenario",
        action="append",
        help="scenarios, repeated or comma-separated (default: all of the robot's): "
        + "; ".join(f"{r}: {', '.join(hcfg.allowed_scenarios(r))}" for r in PUBLISHED),
    )
    p.add_argument(
        "--controller",
        action="append",
        help="controllers, repeated or comma-separated: "
        f"{', '.join(hcfg.allowed_controllers('mistral'))} (default: the published set, "
        + "; ".join(f"{r}: {', '.join(c)}" for r, c in PUBLISHED.items())
        + ")",
    )
    p.add_argument(
        "--duration", type=float, default=10.0, help="seconds per run (default 10; 0 = full)"
    )
    p.add_argument("--workers", type=int, default=2, help="runs in parallel (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/study", help="output directory (default runs/study)")
    p.set_defaults(func=cmd_study)
