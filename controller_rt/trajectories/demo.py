"""The foundation demo reference: smooth sinusoids faded in and out, C² by construction.

q_d,i(t) = A_i w(t) sin(2π f_i t), where w rises from 0 to 1 over ``fade`` seconds
with the quintic smoothstep 10s³ − 15s⁴ + 6s⁵ (zero first and second derivatives at
both ends) and falls back the same way before the end, so position, velocity and
acceleration are continuous and start and end at rest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controller_rt.controllers.base import ReferenceTable


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.clip(s, 0.0, 1.0)
    w = s**3 * (10 - 15 * s + 6 * s * s)
    dw = 30 * s**2 * (1 - s) ** 2
    ddw = 60 * s * (1 - s) * (1 - 2 * s)
    return w, dw, ddw


def fade_window(t: np.ndarray, duration: float, fade: float) -> tuple[np.ndarray, ...]:
    """w(t), ẇ, ẅ: 0 → 1 over [0, fade], 1, then 1 → 0 over [duration − fade, duration]."""
    fade = min(fade, duration / 2)
    up, dup, ddup = _smoothstep(t / fade)
    dn, ddn, dddn = _smoothstep((duration - t) / fade)
    w = up * dn
    dw = dup / fade * dn - up * ddn / fade
    ddw = ddup / fade**2 * dn - 2 * dup * ddn / fade**2 + up * dddn / fade**2
    return w, dw, ddw


def demo_reference(
    period: float,
    duration: float,
    amplitudes: Sequence[float] = (0.05, 0.03),
    frequencies: Sequence[float] = (0.5, 0.8),
    fade: float = 1.0,
) -> ReferenceTable:
    """Sample the demo reference at ``period`` over ``duration`` seconds."""
    n = round(duration / period)
    t = np.arange(n) * period
    a = np.asarray(amplitudes, dtype=float)
    f = np.asarray(frequencies, dtype=float)
    if a.shape != f.shape:
        raise ValueError(f"{a.size} amplitudes for {f.size} frequencies")
    w, dw, ddw = fade_window(t, duration, fade)
    ph = 2 * np.pi * np.outer(t, f)
    om = 2 * np.pi * f
    s, c = np.sin(ph), np.cos(ph)
    q = a * w[:, None] * s
    qd = a * (dw[:, None] * s + w[:, None] * om * c)
    qdd = a * (ddw[:, None] * s + 2 * dw[:, None] * om * c - w[:, None] * om**2 * s)
    return ReferenceTable(t=t, q=q, qdot=qd, qddot=qdd)
