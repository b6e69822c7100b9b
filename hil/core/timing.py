"""Timing statistics of a cyclic loop (docs/design.md §5), as a pure function over arrays.

Shared by ``hil analyze`` (from a recording) and the controller's own end-of-run
report (from its in-memory arrays), so the two cannot disagree.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Distribution:
    """Summary of one timing quantity (same unit as the input, typically ns)."""

    min: float
    mean: float
    p50: float
    p99: float
    p999: float
    max: float
    count: int


@dataclass(frozen=True)
class TimingStats:
    """Per-run timing figures: one distribution per quantity plus the miss record."""

    quantities: dict[str, Distribution]
    cycles: int
    misses: int
    longest_miss_run: int
    last_miss_time: float | None  # same unit as ``t``; None if no miss

    def as_dict(self) -> dict[str, object]:
        d = asdict(self)
        return d


def distribution(x: np.ndarray) -> Distribution:
    """min / mean / p50 / p99 / p99.9 / max of ``x`` (NaN-free, non-empty)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        raise ValueError("timing distribution of an empty array is undefined")
    p50, p99, p999 = np.percentile(a, [50.0, 99.0, 99.9])
    return Distribution(
        float(a.min()),
        float(a.mean()),
        float(p50),
        float(p99),
        float(p999),
        float(a.max()),
        int(a.size),
    )


def longest_run(flags: np.ndarray) -> int:
    """Length of the longest run of consecutive true values."""
    f = np.asarray(flags, dtype=bool)
    if not f.any():
        return 0
    # boundaries of runs of True: diff of the padded int array
    d = np.diff(np.concatenate(([0], f.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return int((ends - starts).max())


def timing_stats(
    quantities: dict[str, np.ndarray], missed: np.ndarray, t: np.ndarray
) -> TimingStats:
    """Statistics of each array in ``quantities``, the miss count, longest miss run,
    and the time (from ``t``, one entry per cycle) of the last miss."""
    m = np.asarray(missed, dtype=bool)
    tt = np.asarray(t)
    if tt.shape != m.shape:
        raise ValueError(f"t has shape {tt.shape} but missed has {m.shape}; expected equal")
    idx = np.flatnonzero(m)
    return TimingStats(
        quantities={k: distribution(v) for k, v in quantities.items()},
        cycles=int(m.size),
        misses=int(idx.size),
        longest_miss_run=longest_run(m),
        last_miss_time=None if idx.size == 0 else float(tt[idx[-1]]),
    )


def histogram(x: np.ndarray, bins: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Counts and bin edges of ``x`` (for the report and the plot)."""
    counts, edges = np.histogram(np.asarray(x, dtype=float), bins=bins)
    return counts, edges
