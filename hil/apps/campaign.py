"""``hil faults run``: the fault-injection campaign (docs/design.md §5) — one two-process run per
schedule entry, judged against the entry's expectation.

Each entry of a schedule (default ``hil/presets/faults_default.toml``) runs on its own
(``RunConfig.faults``/``fault`` make both processes apply it); ``kill_process`` entries
are carried out here, by SIGKILLing the named process mid-run through the
:func:`hil.apps.run.launch` ``on_started`` hook. For every injection the campaign reports:

- detected or not, and by what: an EMCY at the master, the drive report (first missed
  RPDO, length errors, unknown frames, SYNC/heartbeat losses) or the controller trip;
- the detection latency, from the first injection to the first detection, in SYNC
  cycles of emulated time (and ms); for a killed process, in ms of wall time (no SYNC
  clock runs on after a kill in lockstep);
- the reaction (trip kind and message, or the drives' EMCY and the state it led to);
- the final drive states, and whether the safe state was reached in time: no drive
  left in OPERATION_ENABLED, every brake engaged (when the drives have one), and after a
  fault-stop or a drive fault every drive out of OPERATION_ENABLED within
  ``safe_within_cycles`` of the detection (from the recorded state-change events);
- whether the recording is complete up to the end (recorder ``lost == 0`` and the last
  ``/controller`` sample is the last cycle before the trip or the end);
- whether all of that matches the entry's expectation.

Detection cycles use one clock: the SYNC index (the first SYNC is cycle 0), which is how
the fault wrapper counts cycles, how the master stamps EMCY and what the drives' time
stamps divide to; a controller trip at loop cycle ``k`` is SYNC ``enable_cycles + k``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hil.apps.run import Procs, _parse_sets, launch
from hil.core import config as hcfg
from hil.core.faults.schedule import (
    Fault,
    FaultSchedule,
    FaultScheduleError,
    OtherFault,
    default_campaign_path,
    load_schedule,
)

log = logging.getLogger(__name__)

# (assumed) after a fault-stop or a drive fault every drive must have left Operation
# Enabled within this many cycles of the detection (10 ms at 2 kHz); a schedule's
# [campaign] safe_within_cycles overrides it.
SAFE_WITHIN_CYCLES = 20
START_RETRIES = 1
# Run settings the campaign changes from the run defaults (``--set`` overrides them).
# lockstep_watchdog: in lockstep the drives' SYNC timeout is this wall-clock watchdog
# (2 s by default). It must fire before the master's reply timeout (1 s) and the drives'
# master-heartbeat timeout (1 s), as the 1.5-period SYNC timeout does in realtime;
# otherwise a lost SYNC ends in a heartbeat loss (0x8130) or a no_reply trip instead of
# the SYNC timeout (0x8100) the campaign expects, depending on which wall clock wins.
CAMPAIGN_DEFAULTS: dict[str, Any] = {"lockstep_watchdog": 0.5}
DRIVE_SIDE_LINES = ("SYNC timeout", "master heartbeat lost")


@dataclass
class Detection:
    """One sign that the fault was noticed; ``cycle`` is a SYNC index (None: unknown)."""

    cycle: int | None
    source: str


@dataclass
class EntryResult:
    """The campaign's verdict on one injection (one row of the table)."""

    name: str
    kind: str
    status: int
    injected: bool
    inject_cycle: int | None
    detected: bool
    detected_by: str
    latency_cycles: int | None
    latency_ms: float | None
    latency_clock: str  # "emulated" (SYNC cycles) or "wall" (after a process kill)
    reaction: str
    final_states: dict[str, str]
    brakes: dict[str, bool]
    safe: bool | None
    safe_note: str
    recording: str
    recording_ok: bool | None
    expect_detected: bool | None
    expect_within_cycles: int | None
    expect_emcy: list[str]
    matches: bool
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    message: str = ""  # the run's failure message (hil.apps.run.launch), if any
    run_dir: str = ""
    wall_s: float = 0.0


# -- one entry ---------------------------------------------------------------------


def _wait_for_line(path: Path, texts: Sequence[str], timeout: float, stop: threading.Event) -> bool:
    """Poll a log file until a line contains one of ``texts`` (a condition, with a deadline)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not stop.is_set():
        if path.exists():
            text = path.read_text(errors="replace")
            if any(t in text for t in texts):
                return True
        stop.wait(0.01)
    return False


class Killer:
    """Carries out a ``kill_process`` entry: SIGKILL the named process ``at_s`` seconds
    of wall time after the controller logged the start of its cyclic loop, then time the
    other side's detection (wall clock: after a kill no SYNC clock advances in lockstep)."""

    def __init__(self, fault: OtherFault, run_dir: Path) -> None:
        self.fault = fault
        self.which = str(fault.params.get("which", ""))
        if self.which not in ("controller", "drive_emulator"):
            raise FaultScheduleError(
                fault.name, "which", self.which, "controller or drive_emulator"
            )
        self.at_s = float(fault.params.get("at_s", 0.0))
        self.run_dir = run_dir
        self.killed_at: float | None = None
        self.detected_at: float | None = None
        self.error = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __call__(self, procs: Procs) -> None:
        self._thread = threading.Thread(target=self._run, args=(procs,), daemon=True)
        self._thread.start()

    def _run(self, procs: Procs) -> None:
        ctl_log = self.run_dir / "controller.log"
        drv_log = self.run_dir / "drive_emulator.log"
        if not _wait_for_line(ctl_log, ["cyclic loop started"], 60.0, self._stop):
            self.error = "the cyclic loop never started"
            return
        self._stop.wait(self.at_s)
        victim = procs[self.which]
        if victim.poll() is not None:
            self.error = f"{self.which} had already ended"
            return
        os.kill(victim.pid, signal.SIGKILL)
        self.killed_at = time.monotonic()
        if self.which == "controller":
            # the drives protect themselves: wait for their SYNC timeout or heartbeat
            # loss, then end the drive emulator (nothing else would stop it)
            if _wait_for_line(drv_log, DRIVE_SIDE_LINES, 15.0, self._stop):
                self.detected_at = time.monotonic()
            drv = procs["drive_emulator"]
            if drv.poll() is None:
                drv.send_signal(signal.SIGTERM)
        elif _wait_for_line(ctl_log, ["fault-stop"], 15.0, self._stop):
            self.detected_at = time.monotonic()

    def join(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)


def _fmt_code(code: int | str) -> str:
    return code if isinstance(code, str) else f"0x{code:04X}"


def _recording_check(
    run_dir: Path, result: dict[str, Any] | None, end_k: int | None
) -> tuple[bool | None, str]:
    """Is the recording complete up to the end? (None: not recorded / not decidable)."""
    mcap = run_dir / "run.mcap"
    if not mcap.exists():
        return False, "no run.mcap"
    from hil.apps.analysis.reader import read_recording

    rec = read_recording(str(mcap), {"/controller"})
    samples = rec.topics.get("/controller", [])
    last_k = samples[-1].msg.cycle if samples else -1
    rep = (result or {}).get("recorder")
    lost = None if rep is None else rep.get("lost")
    parts = [f"{len(samples)} /controller samples, last cycle {last_k}"]
    if lost is None:
        parts.append("no recorder report")
    else:
        parts.append(f"lost {lost}")
    if rec.truncated:
        parts.append("file truncated")
    if end_k is None:
        return None, ", ".join(parts)
    ok = lost == 0 and last_k >= end_k - 1
    if last_k < end_k - 1:
        parts.append(f"short of cycle {end_k - 1}")
    return ok, ", ".join(parts)


def _drive_events(run_dir: Path, period_ns: int) -> dict[int, int]:
    """SYNC index at which each drive last left OPERATION_ENABLED (from /events)."""
    mcap = run_dir / "run.mcap"
    if not mcap.exists():
        return {}
    from hil.apps.analysis.reader import read_recording

    rec = read_recording(str(mcap), {"/events"})
    left: dict[int, int] = {}
    for s in rec.topics.get("/events", []):
        m = s.msg
        if "OPERATION_ENABLED ->" in m.text and m.node:
            left[int(m.node)] = round(m.t_ns / period_ns)
    return left


def _inject_cycle(
    fault: Fault, result: dict[str, Any] | None, drives: dict[str, Any] | None, rate_hz: float
) -> int | None:
    if isinstance(fault, OtherFault):
        p = fault.params
        if fault.kind == "controller_overrun":
            if result is None:
                return None
            return int(result["enable_cycles"]) + int(p["cycles"][0])
        if fault.kind == "payload_step":
            fired = [e for e in (drives or {}).get("plant_events", []) if fault.name in e["what"]]
            return round(fired[0]["t"] * rate_hz) if fired else None
        if "at_s" in p:  # sensor faults: applied from at_s of emulated time on
            return round(float(p["at_s"]) * rate_hz)
        return None
    cycles = [
        int(i["cycle"])
        for src in (result, drives)
        for i in (src or {}).get("injections", [])
        if i.get("rule") == fault.name
    ]
    return min(cycles) if cycles else None


def _detections(
    result: dict[str, Any] | None, drives: dict[str, Any] | None, rate_hz: float
) -> list[Detection]:
    out: list[Detection] = []
    if result is not None:
        for e in result.get("emcy", []):
            out.append(Detection(int(e["cycle"]), f"EMCY {e['code']} node {e['node']} at master"))
        trip = result.get("trip")
        if trip:
            cyc = int(result["enable_cycles"]) + int(trip["cycle"])
            out.append(Detection(cyc, f"trip {trip['kind']}"))
    if drives is not None:
        for node, d in drives.get("drives", {}).items():
            t = d.get("first_missed_rpdo_t")
            if t is not None:
                out.append(Detection(round(t * rate_hz), f"node {node} missed RPDO"))
            if d.get("rpdo_length_errors"):
                out.append(Detection(None, f"node {node} PDO length error"))
            if d.get("emcy"):
                out.append(Detection(None, f"node {node} sent EMCY {','.join(d['emcy'])}"))
        if drives.get("unknown_frames"):
            ids = ",".join(drives.get("unknown_ids", {}))
            out.append(Detection(None, f"drives saw unknown frames {ids}"))
        # sync_losses / heartbeat_losses are not counted on their own: in lockstep they
        # are wall-clock watchdogs that also fire outside Operation Enabled (a stalled
        # start-up or the end of a run on a loaded machine); when they hit a running
        # drive its EMCY (0x8100 / 0x8130) reaches the master and counts, with its cycle.
    return out


def _reaction(result: dict[str, Any] | None, drives: dict[str, Any] | None) -> str:
    parts = []
    trip = (result or {}).get("trip")
    if trip:
        parts.append(f"fault-stop {trip['kind']}: {trip['message']}")
    for node, d in (drives or {}).get("drives", {}).items():
        if d.get("emcy"):
            parts.append(f"node {node} EMCY {','.join(d['emcy'])} -> {d['state']}")
    return "; ".join(parts) or "none"


def judge(
    fault: Fault,
    cfg: hcfg.RunConfig,
    status: int,
    result: dict[str, Any] | None,
    drives: dict[str, Any] | None,
    run_dir: Path,
    killer: Killer | None = None,
    safe_within: int = SAFE_WITHIN_CYCLES,
) -> EntryResult:
    """Turn one run's reports into the campaign's row for ``fault``."""
    rate = cfg.rate_hz
    period_ns = round(1e9 / rate)
    exp = fault.expect
    problems: list[str] = []
    kill = killer is not None
    dets = _detections(result, drives, rate)
    inject: int | None
    if killer is not None:
        injected = killer.killed_at is not None
        if killer.error:
            problems.append(f"kill: {killer.error}")
        inject = None
        if injected and killer.which == "controller" and drives is not None:
            inject = int(drives["cycles"])  # the first SYNC that never came
        elif injected and result is not None:
            inject = int(result["enable_cycles"]) + int(result["cycles"])
    else:
        inject = _inject_cycle(fault, result, drives, rate)
        injected = inject is not None
    if injected and inject is not None and not kill:
        dets = [d for d in dets if d.cycle is None or d.cycle >= inject]
    detected = injected and bool(dets)
    if kill and killer is not None:
        detected = detected and killer.detected_at is not None
    timed = sorted((d for d in dets if d.cycle is not None), key=lambda d: d.cycle or 0)
    latency_cycles: int | None = None
    latency_ms: float | None = None
    clock = "emulated"
    if kill and killer is not None and killer.killed_at and killer.detected_at:
        clock = "wall"
        latency_ms = (killer.detected_at - killer.killed_at) * 1e3
        latency_cycles = math.ceil(latency_ms * 1e-3 * rate)
    elif detected and timed and inject is not None:
        latency_cycles = int(timed[0].cycle or 0) - inject
        latency_ms = latency_cycles * 1e3 / rate
    first = timed[0].source if timed else (dets[0].source if dets else "")
    detected_by = "; ".join(dict.fromkeys([first, *(d.source for d in dets)])) if detected else ""

    if drives is not None:
        final = {n: d["state"] for n, d in drives["drives"].items()}
        brakes = {n: bool(d["brake"]) for n, d in drives["drives"].items()}
    else:
        final = dict((result or {}).get("final_states", {}))
        brakes = {}
    safe: bool | None
    if drives is None:
        safe, note = None, "no drive report (drive emulator killed): states as the master last saw"
    else:
        bad = [n for n, s in final.items() if s == "OPERATION_ENABLED"]
        open_brakes = [n for n, b in brakes.items() if not b] if cfg.has_brake else []
        safe = not bad and not open_brakes
        notes = []
        if bad:
            notes.append(f"node(s) {','.join(bad)} left in OPERATION_ENABLED")
        if open_brakes:
            notes.append(f"brake open at node(s) {','.join(open_brakes)}")
        tripped = bool((result or {}).get("trip")) or any(s == "FAULT" for s in final.values())
        if tripped and detected and timed and cfg.record:
            left = _drive_events(run_dir, period_ns)
            t_det = int(timed[0].cycle or 0)
            after = [c - t_det for c in left.values() if c >= t_det - 1]
            if after:
                worst = max(after)
                notes.append(f"all drives out of OPERATION_ENABLED {worst} cycles after detection")
                if worst > safe_within:
                    safe = False
                    notes.append(f"later than {safe_within} cycles")
        note = "; ".join(notes) or "ok"

    rec_ok: bool | None = None
    rec_note = "not recorded"
    if cfg.record:
        end_k: int | None = None
        if result is not None:
            trip = result.get("trip")
            end_k = int(trip["cycle"]) if trip else int(result["cycles"])
        rec_ok, rec_note = _recording_check(run_dir, result, end_k)

    # -- the expectation ---------------------------------------------------------------
    if not kill and status not in (0, 3):
        problems.append(f"run failed with exit status {status}")
    if not injected:
        problems.append("nothing was injected")
    if exp.detected is not None and detected != exp.detected:
        problems.append("detected" if detected else "not detected")
    if exp.detected and detected and exp.within_cycles is not None:
        if kill and cfg.mode == "lockstep":
            pass  # the bound is a realtime one; lockstep detects on wall-clock watchdogs
        elif latency_cycles is None:
            problems.append("latency not measurable")
        elif latency_cycles > exp.within_cycles:
            problems.append(f"latency {latency_cycles} > {exp.within_cycles} cycles")
    codes = {str(e["code"]) for e in (result or {}).get("emcy", [])}
    for d in (drives or {}).get("drives", {}).values():
        codes.update(d.get("emcy", []))
    missing = [_fmt_code(c) for c in exp.emcy if _fmt_code(c) not in codes]
    if missing:
        problems.append(f"EMCY {','.join(missing)} not seen")
    if safe is False:
        problems.append("safe state not reached: " + note)
    if rec_ok is False and not kill:
        problems.append("recording incomplete: " + rec_note)
    return EntryResult(
        name=fault.name,
        kind=fault.kind,
        status=status,
        injected=injected,
        inject_cycle=inject,
        detected=detected,
        detected_by=detected_by,
        latency_cycles=latency_cycles,
        latency_ms=latency_ms,
        latency_clock=clock,
        reaction=_reaction(result, drives),
        final_states=final,
        brakes=brakes,
        safe=safe,
        safe_note=note,
        recording=rec_note,
        recording_ok=rec_ok,
        expect_detected=exp.detected,
        expect_within_cycles=exp.within_cycles,
        expect_emcy=[_fmt_code(c) for c in exp.emcy],
        matches=not problems,
        problems=problems,
        run_dir=str(run_dir),
    )


def run_entry(
    fault: Fault,
    base: hcfg.RunConfig,
    schedule: str,
    run_dir: Path,
    safe_within: int = SAFE_WITHIN_CYCLES,
) -> EntryResult:
    """Run ``base`` with the one entry ``fault`` of ``schedule`` injected, and judge it."""
    cfg = hcfg.from_mapping(
        {"faults": schedule, "fault": fault.name, "run_id": uuid.uuid4().hex[:8]}, base
    )
    killer = None
    if isinstance(fault, OtherFault) and fault.kind == "kill_process":
        killer = Killer(fault, run_dir)
    t0 = time.monotonic()
    notes = []
    for attempt in range(1 + START_RETRIES):
        try:
            out = launch(cfg, run_dir, on_started=killer)
        finally:
            if killer is not None:
                killer.join()
        res = judge(
            fault, out.config, out.status, out.result, out.drives, run_dir, killer, safe_within
        )
        started = _loop_started(run_dir)
        if attempt == START_RETRIES or (started and (res.injected or out.status == 0)):
            break
        # every fault starts after the cyclic loop: a run that never got there, or that
        # ended before the injection, failed on the machine (a loaded one: process,
        # Zenoh, boot-up or wall-clock heartbeat timeouts), not because of the fault;
        # run it again once, and say so
        lines = out.message.strip().splitlines()
        why = lines[-1] if lines else f"exit status {out.status}"
        what = "start-up failed" if not started else "ended before the injection"
        notes.append(f"{what} ({why}), run again")
        log.warning("%s: %s (%s); running it again", fault.name, what, why)
        cfg = hcfg.from_mapping({"run_id": uuid.uuid4().hex[:8]}, cfg)
        if killer is not None:
            killer = Killer(killer.fault, run_dir)
    res.notes = notes
    res.message = out.message.strip()
    res.wall_s = time.monotonic() - t0
    return res


def _loop_started(run_dir: Path) -> bool:
    log_path = run_dir / "controller.log"
    return log_path.exists() and "cyclic loop started" in log_path.read_text(errors="replace")


# -- the campaign ------------------------------------------------------------------


@dataclass
class CampaignResult:
    rows: list[EntryResult]
    schedule: str
    config: dict[str, Any]

    @property
    def expected(self) -> list[EntryResult]:
        return [r for r in self.rows if r.expect_detected]

    @property
    def coverage(self) -> tuple[int, int]:
        """(detected, injected) over the entries that expect detection."""
        exp = [r for r in self.expected if r.injected]
        return sum(r.detected for r in exp), len(exp)

    @property
    def all_match(self) -> bool:
        return all(r.matches for r in self.rows)


def run_campaign(
    sched: FaultSchedule,
    schedule_ref: str,
    base: hcfg.RunConfig,
    out_dir: Path,
    only: Sequence[str] = (),
    workers: int = 2,
    progress: Callable[[EntryResult], None] | None = None,
) -> CampaignResult:
    """Run every entry (or those named in ``only``) in ``workers`` parallel runs."""
    names = sched.names()
    unknown = [n for n in only if n not in names]
    if unknown:
        raise FaultScheduleError(
            sched.source, "--only", unknown, f"entry names of the schedule: {', '.join(names)}"
        )
    faults = [f for f in sched.faults if not only or f.name in only]
    safe_within = int(sched.campaign.get("safe_within_cycles", SAFE_WITHIN_CYCLES))
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[str, EntryResult] = {}
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futs = {
            pool.submit(run_entry, f, base, schedule_ref, out_dir / f.name, safe_within): f
            for f in faults
        }
        for fut in as_completed(futs):
            r = fut.result()
            rows[r.name] = r
            if progress is not None:
                progress(r)
    ordered = [rows[f.name] for f in faults]
    return CampaignResult(ordered, sched.source, json.loads(base.to_json()))


# -- reporting ---------------------------------------------------------------------

_COLUMNS = (
    "name",
    "kind",
    "injected",
    "inject_cycle",
    "detected",
    "latency_cycles",
    "latency_ms",
    "latency_clock",
    "detected_by",
    "reaction",
    "final_states",
    "safe",
    "safe_note",
    "recording_ok",
    "recording",
    "expect_detected",
    "expect_within_cycles",
    "matches",
    "problems",
    "notes",
    "status",
    "message",
    "run_dir",
)


def _yn(v: bool | None) -> str:
    return "-" if v is None else ("yes" if v else "no")


def format_table(c: CampaignResult) -> str:
    head = (
        f"{'entry':<25} {'det':>3} {'lat cyc':>7} {'lat ms':>8} {'safe':>4} {'rec':>3} "
        f"{'exp':>4} {'ok':>3}  final states / reaction"
    )
    lines = [head, "-" * len(head)]
    for r in c.rows:
        lat = "-" if r.latency_cycles is None else str(r.latency_cycles)
        ms = (
            "-"
            if r.latency_ms is None
            else f"{r.latency_ms:.1f}" + ("w" if r.latency_clock == "wall" else "")
        )
        exp = "-" if r.expect_detected is None else ("det" if r.expect_detected else "none")
        states = ",".join(f"{n}:{s}" for n, s in r.final_states.items())
        if r.safe is None and r.final_states:
            states += " (master's last view)"
        lines.append(
            f"{r.name:<25} {_yn(r.detected):>3} {lat:>7} {ms:>8} {_yn(r.safe):>4} "
            f"{_yn(r.recording_ok):>3} {exp:>4} {_yn(r.matches):>3}  {states}"
        )
        lines.append(f"{'':<27}reaction: {r.reaction}")
        if r.detected_by:
            lines.append(f"{'':<27}detected by: {r.detected_by}")
        for n in r.notes:
            lines.append(f"{'':<27}note: {n}")
        if r.status not in (0, 3) and r.message:
            lines.append(f"{'':<27}run message: {r.message.splitlines()[-1]}")
        if r.problems:
            lines.append(f"{'':<27}NOT AS EXPECTED: {'; '.join(r.problems)}")
    det, inj = c.coverage
    lines.append("(lat ms with 'w': wall-clock ms after a process kill)")
    lines.append(f"coverage: {det}/{inj}")
    return "\n".join(lines)


def write_tables(c: CampaignResult, out_dir: Path) -> tuple[Path, Path]:
    js = out_dir / "campaign.json"
    det, inj = c.coverage
    js.write_text(
        json.dumps(
            {
                "schedule": c.schedule,
                "config": c.config,
                "coverage": {"detected": det, "injected": inj},
                "all_match": c.all_match,
                "rows": [asdict(r) for r in c.rows],
            },
            indent=1,
        )
    )
    cs = out_dir / "campaign.csv"
    with cs.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(_COLUMNS)
        for r in c.rows:
            d = asdict(r)
            w.writerow(
                [json.dumps(d[k]) if isinstance(d[k], dict | list) else d[k] for k in _COLUMNS]
            )
    return js, cs


# -- command line ------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("schedule", nargs="?", help="schedule TOML (default: faults_default.toml)")
    p.add_argument("--only", nargs="+", default=[], metavar="NAME", help="run only these entries")
    p.add_argument("--robot", default="demo2", help="robot preset (default demo2)")
    p.add_argument("--controller", help="controller name (default: the robot's)")
    p.add_argument("--mode", choices=hcfg.MODES, default="lockstep", help="clock mode")
    p.add_argument(
        "--duration", type=float, default=1.0, help="seconds of emulated time per run (default 1)"
    )
    p.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    p.add_argument("--no-record", action="store_true", help="no telemetry recording")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--out", default="runs", help="directory for the campaign folder")


def base_config(args: argparse.Namespace) -> hcfg.RunConfig:
    over: dict[str, Any] = dict(CAMPAIGN_DEFAULTS)
    over.update(robot=args.robot, mode=args.mode, duration=args.duration)
    if args.controller:
        over["controller"] = args.controller
    if args.no_record:
        over["record"] = False
    over.update(_parse_sets(args.set or []))
    return hcfg.load(None, over)


def cmd_run(args: argparse.Namespace) -> int:
    try:
        path = args.schedule or str(default_campaign_path())
        sched = load_schedule(path)
        ref = "default" if not args.schedule else str(Path(args.schedule).resolve())
        base = base_config(args)
    except (OSError, FaultScheduleError, hcfg.ConfigError) as exc:
        print(f"hil faults run: {exc}", file=sys.stderr)
        return 2
    out_dir = Path(args.out) / f"campaign-{uuid.uuid4().hex[:8]}"
    n = len(args.only) if args.only else len(sched.faults)
    from tqdm import tqdm

    bar = tqdm(total=n, desc="campaign", unit="run", file=sys.stderr)

    def progress(r: EntryResult) -> None:
        bar.set_postfix_str(f"{r.name}: {'ok' if r.matches else 'NOT AS EXPECTED'}")
        bar.update(1)

    try:
        c = run_campaign(sched, ref, base, out_dir, args.only, args.workers, progress)
    except FaultScheduleError as exc:
        print(f"hil faults run: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    print(f"campaign {sched.source}: {len(c.rows)} runs, {base.robot}, {base.mode}")
    print(format_table(c))
    js, cs = write_tables(c, out_dir)
    print(f"tables: {js} {cs}")
    return 0 if c.all_match else 1


def register(subparsers: Any) -> None:
    """Add ``run`` to the ``hil faults`` actions."""
    p = subparsers.add_parser(
        "run",
        help="run the fault-injection campaign: one run per entry, judged",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=cmd_run)


__all__ = [
    "CampaignResult",
    "EntryResult",
    "Killer",
    "format_table",
    "judge",
    "register",
    "run_campaign",
    "run_entry",
    "write_tables",
]
