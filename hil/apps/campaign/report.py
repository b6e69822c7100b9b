"""The campaign's tables: the terminal table (:func:`format_table`) and the JSON and CSV
files of every row (:func:`write_tables`), one row per schedule entry (docs/design.md §5)."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

from hil.apps.campaign.runner import CampaignResult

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
        if r.latency_cycles is not None and r.latency_clock == "wall":
            lat += "w"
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
            lines.append(f"{'':<27}run: {r.message}")
        if r.problems:
            lines.append(f"{'':<27}NOT AS EXPECTED: {'; '.join(r.problems)}")
    lines.append(
        "(lat with 'w': wall clock after a process kill; else SYNC cycles of emulated time)"
    )
    lines += summary_lines(c)
    return "\n".join(lines)


def summary_lines(c: CampaignResult) -> list[str]:
    """The end of the table: every entry that failed and why, then the counts (passed
    and failed entries, and detections among the entries that expect one)."""
    out = []
    failed = c.failed
    n = len(c.rows)
    if failed:
        out.append(f"FAILED {len(failed)} of {n} entries:")
        out += [f"  {r.name}: {'; '.join(r.problems) or 'not as expected'}" for r in failed]
    det, inj = c.coverage
    verdict = f"{n - len(failed)} of {n} entries as expected"
    verdict += f", {len(failed)} failed" if failed else ""
    out.append(
        f"coverage: {verdict}; detected {det} of the {inj} injections expected to be detected"
    )
    return out


# The columns of a row decided in emulated time: two lockstep campaigns with the same
# seed give the same values (a kill's cycle and latency are wall-clock, left out).
OUTCOME_COLUMNS = (
    "name",
    "injected",
    "inject_cycle",
    "detected",
    "latency_cycles",
    "detected_by",
    "reaction",
    "final_states",
    "safe",
    "safe_note",
    "recording_ok",
    "matches",
    "problems",
)


def outcome_table(c: CampaignResult) -> list[dict[str, object]]:
    """The campaign's outcomes, one dict per entry, without what the wall clock decides:
    the kill entries' cycle, latency and trip message (their reaction is reduced to
    what reacted, e.g. ``fault-stop no_reply``), run times, retry notes and directories."""
    rows = []
    for r in c.rows:
        d = asdict(r)
        row = {k: d[k] for k in OUTCOME_COLUMNS}
        if r.latency_clock == "wall":
            # a SIGKILL lands at a wall-clock moment: the cycle it hit, the latency and
            # the trip message's cycle and missing nodes vary; what reacted does not
            row["inject_cycle"] = row["latency_cycles"] = "wall clock"
            row["reaction"] = "; ".join(p.split(":", 1)[0] for p in r.reaction.split("; "))
        rows.append(row)
    return rows


def write_tables(c: CampaignResult, out_dir: Path) -> tuple[Path, Path]:
    js = out_dir / "campaign.json"
    det, inj = c.coverage
    js.write_text(
        json.dumps(
            {
                "schedule": c.schedule,
                "config": c.config,
                "coverage": {
                    "detected": det,
                    "injected": inj,
                    "passed": len(c.rows) - len(c.failed),
                    "failed": [r.name for r in c.failed],
                },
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
