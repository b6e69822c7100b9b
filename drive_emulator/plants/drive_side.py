"""The drive-side effects stage every plant shares: what happens to the torque command
between the drive's torque register and the mechanics, and to the position between the
mechanics and the drive's position read (docs/design.md §2.4).

Torque side, once per servo period, in this order:

1. **transport delay** of ``transport_delay`` = D + δ extra cycles (D whole, 0 ≤ δ < 1):
   the command applied is the one received D SYNCs earlier, and for a fractional delay
   the period's command switches from the one before to it δ·T into the period, i.e.
   the plant receives (1 − δ)·u_{k−D} + δ·u_{k−D−1} (exact impulse for the switch);
2. **current loop**: the motor torque follows the command through a first-order lag of
   bandwidth ``current_loop_bandwidth`` (Hz; ω_c = 2π·bw). Over a period of length T the
   lag is solved exactly for a command held constant (zero-order hold): the torque state
   moves from τ₀ to τ₁ = u + (τ₀ − u)·e^(−ω_c T), and the plant receives the *mean* torque
   of the period, u + (τ₀ − u)(1 − e^(−ω_c T))/(ω_c T), so the impulse delivered is exact;
3. **torque ripple and cogging**: τ·(1 + r·sin(N_r θ + φ_r)) + A_c·sin(N_c θ + φ_c) with
   the motor angle θ = k_α q. Both sines are averaged over the period at the period's
   start speed (∫ sin(a + b t) over the period, exact at constant speed), so ripple far
   above the servo rate averages out instead of aliasing.

Measured side (what the drive's encoder read sees), after the plant's own noise:

4. **compliance** of the screw between the motor-side encoder and the leg: the encoder
   reads q + F/k_ax with F the motor force of the applied torque (quasi-static; the
   axial resonance is not modelled, docs/design.md §2.4 says why);
5. **encoder resolution**: q rounded to a sensor of ``encoder_bits`` bits per motor
   revolution (0 = off, the drive's own 2^20-count register quantization stays).

Every effect is off at a zero parameter; with all off the stage is not called at all.
The phases φ are drawn from the plant's seed (:meth:`DriveSide.reset`), so a run is
bit-deterministic for a seed. The arithmetic runs in one small numba function per side
on preallocated arrays (``_torque_stage`` / ``_measure_stage``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

# imported for its side effect: it points NUMBA_CACHE_DIR at the plant's cache directory
# before numba compiles (and caches) the stage below
from drive_emulator.plants import hexapod_kernel as _cache  # noqa: F401

# constants array per axis: k_α, force per torque, then scalars
K_ALPHA = 0
K_FORCE = 1
K_PHR = 2  # ripple phase
K_PHC = 3  # cogging phase
K_AXIS = 4  # floats per axis

# state array per axis: torque state, last applied (mean) torque
S_TAU = 0
S_MEAN = 1
S_AXIS = 2


@dataclass(frozen=True)
class DriveSideEffects:
    """Parameters of the drive-side stage (each off at 0); docs/design.md §2.4."""

    current_loop_bandwidth: float = 0.0  # Hz, first-order torque lag; 0 = ideal
    torque_ripple: float = 0.0  # relative amplitude r of the torque ripple
    ripple_periods: int = 6  # N_r ripple periods per motor revolution
    cogging_torque: float = 0.0  # N·m, amplitude A_c of the cogging torque
    cogging_periods: int = 36  # N_c cogging periods per motor revolution
    encoder_bits: int = 0  # bits per motor revolution of the sensor; 0 = off
    transport_delay: float = 0.0  # extra fieldbus cycles between command and current loop
    axial_stiffness: float = 0.0  # N/m, encoder-to-leg compliance; 0 = rigid

    @classmethod
    def of(cls, fields: Any) -> DriveSideEffects:
        """The stage's parameters from any object with (some of) these attributes."""
        kw = {f: getattr(fields, f) for f in cls.__dataclass_fields__ if hasattr(fields, f)}
        return cls(**kw)

    @property
    def torque_side(self) -> bool:
        return (
            self.current_loop_bandwidth > 0.0
            or self.torque_ripple > 0.0
            or self.cogging_torque > 0.0
            or self.transport_delay > 0
            or self.axial_stiffness > 0.0  # the deflection needs the applied torque
        )

    @property
    def measure_side(self) -> bool:
        return self.encoder_bits > 0 or self.axial_stiffness > 0.0


@numba.njit(cache=True)
def _period_sin(a: float, b: float) -> float:  # pragma: no cover - compiled
    """Mean of sin(a + b·s) over s ∈ [0, 1]."""
    if abs(b) < 1e-6:
        return math.sin(a + 0.5 * b)
    return (math.cos(a) - math.cos(a + b)) / b


@numba.njit(cache=True)
def _torque_stage(  # pragma: no cover - compiled
    cmd: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    c: np.ndarray,
    st: np.ndarray,
    hist: np.ndarray,
    p: np.ndarray,
    dt: float,
    out: np.ndarray,
) -> None:
    """One period of the torque side.

    ``p`` = [ω_c, r, N_r, A_c, N_c, D, δ]; ``hist`` ((D + 2) × n) the commands of this and
    the previous periods, newest first."""
    n = cmd.shape[0]
    wc = p[0]
    r = p[1]
    nr = p[2]
    ac = p[3]
    nc = p[4]
    d = int(p[5])
    frac = p[6]
    for j in range(hist.shape[0] - 1, 0, -1):
        for i in range(n):
            hist[j, i] = hist[j - 1, i]
    for i in range(n):
        hist[0, i] = cmd[i]
    a = math.exp(-wc * dt) if wc > 0.0 else 0.0
    g = (1.0 - a) / (wc * dt) if wc > 0.0 else 0.0  # off: the command at once
    for i in range(n):
        u = hist[d, i]
        if frac > 0.0:
            u = (1.0 - frac) * u + frac * hist[d + 1, i]
        tau0 = st[S_AXIS * i + S_TAU]
        mean = u + (tau0 - u) * g
        st[S_AXIS * i + S_TAU] = u + (tau0 - u) * a
        o = K_AXIS * i
        th = c[o + K_ALPHA] * q[i]
        dth = c[o + K_ALPHA] * qd[i] * dt
        if r > 0.0:
            mean = mean * (1.0 + r * _period_sin(nr * th + c[o + K_PHR], nr * dth))
        if ac > 0.0:
            mean += ac * _period_sin(nc * th + c[o + K_PHC], nc * dth)
        st[S_AXIS * i + S_MEAN] = mean
        out[i] = mean


@numba.njit(cache=True)
def _measure_stage(  # pragma: no cover - compiled
    q: np.ndarray, c: np.ndarray, st: np.ndarray, ik: float, counts: float, out: np.ndarray
) -> None:
    """q + F/k_ax (``ik`` = 1/k_ax, 0 = rigid), rounded to ``counts`` per revolution."""
    for i in range(q.shape[0]):
        o = K_AXIS * i
        v = q[i] + ik * c[o + K_FORCE] * st[S_AXIS * i + S_MEAN]
        if counts > 0.0:
            step = 2.0 * math.pi / (counts * c[o + K_ALPHA])
            v = round(v / step) * step
        out[i] = v


class DriveSide:
    """The stage of one plant's ``n`` axes (k_α in rad/m, force per N·m of torque)."""

    def __init__(
        self, effects: DriveSideEffects, k_alpha: np.ndarray, force_per_torque: np.ndarray
    ) -> None:
        n = len(k_alpha)
        self.effects = e = effects
        self.n = n
        self.torque_side = e.torque_side
        self.measure_side = e.measure_side
        self._c = np.zeros(K_AXIS * n)
        self._c[K_ALPHA::K_AXIS] = k_alpha
        self._c[K_FORCE::K_AXIS] = force_per_torque
        self._st = np.zeros(S_AXIS * n)
        whole = math.floor(e.transport_delay)
        self._hist = np.zeros((whole + 2, n))
        self._p = np.array(
            [
                2.0 * math.pi * e.current_loop_bandwidth,
                e.torque_ripple,
                float(e.ripple_periods),
                e.cogging_torque,
                float(e.cogging_periods),
                float(whole),
                e.transport_delay - whole,
            ]
        )
        self._ik = 1.0 / e.axial_stiffness if e.axial_stiffness > 0.0 else 0.0
        self._counts = float(2**e.encoder_bits) if e.encoder_bits > 0 else 0.0
        self.applied = np.zeros(n)  # the mean torque of the last period (N·m)
        self.q_out = np.zeros(n)  # the last measured-side output (m)

    def reset(self, seed: int) -> None:
        """Zero torque state and FIFO; ripple and cogging phases from ``seed`` (a stream
        of its own, so the plant's other draws do not depend on this stage)."""
        rng = np.random.default_rng([seed, 402])
        self._c[K_PHR::K_AXIS] = rng.uniform(0.0, 2.0 * math.pi, self.n)
        self._c[K_PHC::K_AXIS] = rng.uniform(0.0, 2.0 * math.pi, self.n)
        self._st[:] = 0.0
        self._hist[:] = 0.0
        self.applied[:] = 0.0

    @property
    def torque_state(self) -> np.ndarray:
        """The current-loop torque at the end of the last period (N·m), per axis."""
        return self._st[S_TAU::S_AXIS].copy()

    def torque(self, cmd: np.ndarray, q: np.ndarray, qd: np.ndarray, dt: float) -> np.ndarray:
        """The torque the mechanics receive over this period for command ``cmd`` at the
        period's start joints (q, q̇); a view, valid until the next call."""
        _torque_stage(
            np.asarray(cmd, dtype=float),
            q,
            qd,
            self._c,
            self._st,
            self._hist,
            self._p,
            dt,
            self.applied,
        )
        return self.applied

    def measured(self, q: np.ndarray) -> np.ndarray:
        """What the encoder read sees of the (noisy) joint positions ``q``; a view."""
        _measure_stage(q, self._c, self._st, self._ik, self._counts, self.q_out)
        return self.q_out
