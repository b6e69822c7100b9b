"""The overlay plot of two recordings' joint errors for ``hil analyze A.mcap B.mcap``:
one panel per axis, A and B on the same time axis (s from each run's first sample) and
the same scale (µm), so the table's "A vs B" figures (docs/design.md §6) can be seen."""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hil.apps.analysis.reader import Recording
from hil.apps.analysis.report import controller_arrays
from hil.core.metrics import rmse_joint


def _label(rec: Recording, which: str, rmse_q: float) -> str:
    name = os.path.basename(os.path.dirname(rec.path)) or os.path.basename(rec.path)
    return f"{which}: {name} (RMSE_q {rmse_q * 1e6:.2f} µm)"


def write_compare_plot(a: Recording, b: Recording, out_dir: str) -> str | None:
    """Write ``compare_errors.png`` into ``out_dir``: the joint errors of A and B overlaid,
    one panel per axis; None (nothing written) when either has no joint errors."""
    ca, cb = controller_arrays(a), controller_arrays(b)
    if ca is None or cb is None or not ca.e.size or not cb.e.size:
        return None
    n = max(ca.e.shape[1], cb.e.shape[1])
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 2.6 * rows + 0.8), sharex=True, squeeze=False
    )
    la = _label(a, "A", rmse_joint(ca.e))
    lb = _label(b, "B", rmse_joint(cb.e))
    for j in range(rows * cols):
        ax = axes[j // cols][j % cols]
        if j >= n:
            ax.set_visible(False)
            continue
        if j < ca.e.shape[1]:
            ax.plot(ca.t, ca.e[:, j] * 1e6, lw=0.8, color="tab:blue", label=la)
        if j < cb.e.shape[1]:
            ax.plot(cb.t, cb.e[:, j] * 1e6, lw=0.8, color="tab:orange", alpha=0.8, label=lb)
        ax.set_title(f"axis {j + 1}", fontsize=9)
        ax.grid(True, alpha=0.3)
        if j % cols == 0:
            ax.set_ylabel("joint error (µm)")
        if j // cols == rows - 1:
            ax.set_xlabel("t (s)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.suptitle("Joint tracking errors, A and B overlaid", y=0.995, fontsize=10)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.95), ncol=2, fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.86))
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, "compare_errors.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
