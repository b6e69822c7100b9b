"""PNG plots of a recorded run (matplotlib, no display needed)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from hil.apps.analysis.reader import Recording, field_array
from hil.apps.analysis.report import TIMING_FIELDS, controller_arrays


def _save(fig: plt.Figure, path: str) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _lines(ax: plt.Axes, t: np.ndarray, y: np.ndarray, label: str, scale: float = 1.0) -> None:
    for j in range(y.shape[1]):
        ax.plot(t, y[:, j] * scale, lw=0.8, label=f"{label}{j + 1}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=min(6, y.shape[1]))


def write_plots(rec: Recording, out_dir: str) -> list[str]:
    """Write every plot the recording has data for; returns the file paths."""
    os.makedirs(out_dir, exist_ok=True)
    out: list[str] = []
    c = controller_arrays(rec)
    if c is not None and c.e.size:
        fig, ax = plt.subplots(figsize=(10, 4))
        _lines(ax, c.t, c.e, "e", 1e6)
        ax.set(xlabel="t (s)", ylabel="joint error (µm)", title="Joint tracking errors")
        out.append(_save(fig, os.path.join(out_dir, "joint_errors.png")))
    if c is not None and c.x.size and c.x.shape == c.x_d.shape:
        err = c.x_d - c.x
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
        _lines(a1, c.t, err[:, :3], "t", 1e6)
        a1.set(ylabel="translation error (µm)", title="Cartesian errors (FK of measured joints)")
        _lines(a2, c.t, err[:, 3:], "r", np.degrees(1.0) * 1e3)
        a2.set(xlabel="t (s)", ylabel="rotation error (mdeg)")
        out.append(_save(fig, os.path.join(out_dir, "cartesian_errors.png")))
    if c is not None and c.torque.size:
        fig, ax = plt.subplots(figsize=(10, 4))
        _lines(ax, c.t, c.torque, "Γ")
        ax.set(xlabel="t (s)", ylabel="torque (N·m)", title="Commanded motor torques")
        out.append(_save(fig, os.path.join(out_dir, "torques.png")))
    if c is not None and c.gains.size:
        fig, ax = plt.subplots(figsize=(10, 4))
        for j in range(c.gains.shape[1]):
            name = c.gain_names[j] if j < len(c.gain_names) else f"g{j}"
            ax.plot(c.t, c.gains[:, j], lw=0.8, label=name)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=6)
        ax.set(xlabel="t (s)", ylabel="value", title="Adaptive gains / σ")
        out.append(_save(fig, os.path.join(out_dir, "gains.png")))
    tm = rec.messages("/timing")
    if tm:
        fig, axes = plt.subplots(1, len(TIMING_FIELDS), figsize=(14, 3.5))
        for ax, name in zip(axes, TIMING_FIELDS, strict=True):
            v = field_array(tm, name) / 1e3
            ax.hist(v, bins=60, log=True)
            ax.set(xlabel=f"{name[:-3]} (µs)", ylabel="cycles")
        missed = int(field_array(tm, "missed").astype(bool).sum())
        fig.suptitle(f"Cycle timing ({len(tm)} cycles, {missed} missed)")
        out.append(_save(fig, os.path.join(out_dir, "timing_histogram.png")))
    return out
