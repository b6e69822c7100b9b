"""``hil study``: a matrix of scenarios × controllers, each a real two-process run.

Every case is a lockstep ``hil run`` (drive emulator and controller as two processes
on their own CAN bus), submitted as a task to a Dask cluster (:mod:`hil.apps.tasks`: a
local one by default, ``--scheduler`` for an existing one), with a progress bar.
Afterwards the joint errors come from the recorded samples; the Cartesian errors from
the measured joints through forward kinematics (warm-started, as on the hardware), and
beside them the true-pose error the emulator alone can give. Tables in the published
form per scenario: RMSE_q (µm), RMSE_t (µm), RMSE_r (mdeg), the true-pose RMSE_t, peak
torque, energy, and the improvement of each controller over each baseline, written as
CSV and JSON too.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hil.apps.run import launch
from hil.apps.tasks import Executor, SchedulerError, Task, add_cluster_options, executor_from_args
from hil.core import config as hcfg
from hil.core.metrics import improvement, rmse_joint, rmse_rotation, rmse_translation
from hil.core.reports import load_result
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.kinematics import SingularPoseError
from hil.core.robots.hexapod.params import load_hexapod_preset
from hil.core.scenarios import resolve_scenario, scenario_names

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
    s = np.load(run_dir / "samples.npz")
    q, q_d = s["q"], s["q_d"]
    rt = rr = trt = trr = nan
    note = "" if status == 0 else (msg.splitlines() or [f"exit {status}"])[-1][-200:]
    if r.trip is not None:
        note = "FAULT-STOP " + r.trip.message
    if "pose_d" in s and status == 0:
        model = HexapodModel(load_hexapod_preset(robot))
        pose_d = s["pose_d"]
        try:
            pe = pose_d - model.fk_series(q, pose_d[0])
            rt, rr = rmse_translation(pe) * 1e6, math.degrees(rmse_rotation(pe)) * 1e3
        except SingularPoseError as exc:
            note = f"FK failed: {exc}"
        truth = run_dir / "truth.npz"
        if truth.exists():
            t = np.load(truth)
            e0 = r.enable_cycles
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
    workers: int | None = 2,
    seed: int = 0,
    progress: bool = True,
    executor: Executor | None = None,
) -> list[CaseRow]:
    """Run every (scenario, controller) pair as a task (:mod:`hil.apps.tasks`: a local
    cluster of ``workers`` processes unless ``executor`` is given); rows in matrix order."""
    cases = [(sc, c) for sc in scenarios for c in controllers]
    rows: dict[tuple[str, str], CaseRow] = {}

    def one(sc: str, ctl: str, timeout: float | None = None) -> CaseRow:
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
        res = launch(cfg, run_dir, timeout=timeout)
        return _case_row(robot, full.name, ctl, run_dir, res.status, res.message)

    todo = {f"{sc}-{c}": (sc, c) for sc, c in cases}
    batch = [Task(k, one, sc_c, out / k) for k, sc_c in todo.items()]
    ex = executor or Executor(workers=workers)
    try:
        bar = tqdm(
            total=len(cases),
            desc=f"study {robot}",
            unit="run",
            disable=not progress,
            file=sys.stderr,
        )
        for rep in ex.run(batch):
            sc, c = todo[rep.key]
            row = rep.value
            if row is None:  # killed at its time limit, or every attempt raised
                row = CaseRow(robot, sc, c, -1, 0, *(math.nan,) * 7, rep.wall_s, rep.error[-200:])
            if rep.retried:
                row.note = "; ".join(n for n in (row.note, rep.retry_note()) if n)
            rows[(sc, c)] = row
            bar.set_postfix_str(f"{sc}/{c}")
            bar.update(1)
        bar.close()
    finally:
        if executor is None:
            ex.close()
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


def cmd_study(args: argparse.Namespace) -> int:
    robots = args.robot or ["mistral", "foehn"]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    all_rows: list[CaseRow] = []
    for robot in robots:
        if robot not in PUBLISHED:
            print(
                f"hil study: robot {robot!r} is not allowed: one of {', '.join(PUBLISHED)}",
                file=sys.stderr,
            )
            return 2
        try:
            scenarios = (
                [resolve_scenario(robot, s).name for s in args.scenario]
                if args.scenario
                else scenario_names(robot)
            )
        except ValueError as exc:
            print(f"hil study: {exc}", file=sys.stderr)
            return 2
        controllers = args.controller or list(PUBLISHED[robot])
        try:
            with executor_from_args(args) as ex:
                all_rows += run_matrix(
                    robot,
                    scenarios,
                    controllers,
                    args.duration,
                    out,
                    args.workers,
                    args.seed,
                    executor=ex,
                )
        except SchedulerError as exc:
            print(f"hil study: {exc}", file=sys.stderr)
            return 2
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
    p.add_argument("--robot", action="append", help="mistral and/or foehn (default both)")
    p.add_argument("--scenario", action="append", help="scenario (default: all of the robot's)")
    p.add_argument("--controller", action="append", help="controller (default: the published set)")
    p.add_argument(
        "--duration", type=float, default=10.0, help="seconds per run (default 10; 0 = full)"
    )
    p.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    p.add_argument("--seed", type=int, default=0)
    add_cluster_options(p)
    p.add_argument("--out", default="runs/study", help="output directory (default runs/study)")
    p.set_defaults(func=cmd_study)
