"""Cartesian reference paths of the hexapod experiments (docs/design.md §4), C² by construction.

Every path is a function of time returning the pose X_d = [x y z φ θ ψ] (relative to the
home pose; the reference builder adds the home height), its first and second time
derivatives, all analytic. Vectorised: ``evaluate(t)`` takes an array of times and
returns three (N, 6) arrays.

Continuity: a piecewise translation moves between key points with a minimum-jerk time
scaling s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on each segment, so velocity and acceleration are zero
at every key point and the position is C² across segment boundaries whatever the
segment geometry. Periodic components (rotation sinusoids, circles, helicoids) are
multiplied by a C² envelope w(t) that rises from 0 to 1 and falls back with the same
minimum-jerk polynomial, so every path starts and ends at home at rest.

Assumed values (the papers do not publish the point coordinates and segment timing):
- MISTRAL path S: key points A=(0,0,0), B=(0,0,0.05), C=(0.05,0,0.15), D=(0,0,0.10); the
  rising spiral is a conical spiral about the z axis whose radius grows from 0 at B to
  0.05 m at C over 3 turns (the only spiral of radius 0.05 m that joins B and C on the
  axis). Segment times 3 + 18 + 4 + 5 = 30 s, the pass repeated twice. Rotation fade
  2 s at the start and at the end of the 60 s.
- MISTRAL circles: x = r cos 2πft, y = r sin 2πft (centre at the origin), φ, θ, ψ =
  2° sin(2πft + 0, −120°, −240°), and all components under a 5 s fade-in/out (same as
  the FOEHN helicoids), so the reference starts at home. The phase of the circle
  against the rotations is not published; this one gives joint maxima 0.342/0.479/
  0.547 m/s and 2.12/4.15/5.42 m/s² (published 0.35/0.46/0.53 and 2.35/4.55/6.0); the
  other choice (x = r sin, y = r cos) gives 0.376/0.526/0.602 and 2.32/4.54/5.93.
- FOEHN path E: segment times 8 + 24 + 8 + 10 = 50 s, rotation fade 2 s.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

Array = np.ndarray
#: geometry of one segment: s (N,) in [0, 1] -> (p, dp/ds, d²p/ds²), each (N, 3)
Geometry = Callable[[Array], tuple[Array, Array, Array]]


def min_jerk(tau: Array) -> tuple[Array, Array, Array]:
    """Minimum-jerk scaling s(τ) and its first two τ-derivatives, τ clipped to [0, 1]."""
    u = np.clip(tau, 0.0, 1.0)
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


def envelope(t: Array, duration: float, fade: float) -> tuple[Array, Array, Array]:
    """C² window: 0 → 1 over ``fade`` seconds, 1, then 1 → 0 over the last ``fade``.

    Returns w, ẇ, ẅ. ``fade = 0`` gives a constant 1.
    """
    t = np.asarray(t, dtype=float)
    if fade <= 0.0:
        one = np.ones_like(t)
        return one, np.zeros_like(t), np.zeros_like(t)
    if 2.0 * fade > duration:
        raise ValueError(f"fade {fade} s is longer than half the duration {duration} s")
    s1, d1, dd1 = min_jerk(t / fade)
    s2, d2, dd2 = min_jerk((duration - t) / fade)
    # rising part times falling part: each is 1 outside its own ramp
    w = s1 * s2
    wd = d1 / fade * s2 - s1 * d2 / fade
    wdd = dd1 / fade**2 * s2 - 2.0 * d1 * d2 / fade**2 + s1 * dd2 / fade**2
    return w, wd, wdd


def line(a: tuple[float, float, float], b: tuple[float, float, float]) -> Geometry:
    """Straight segment from a to b."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = pb - pa

    def geom(s: Array) -> tuple[Array, Array, Array]:
        n = s.shape[0]
        return pa + s[:, None] * d, np.broadcast_to(d, (n, 3)), np.zeros((n, 3))

    return geom


def conical_spiral(
    start: tuple[float, float, float], radius: float, turns: float, rise: float
) -> Geometry:
    """Spiral about the vertical axis through ``start``: radius 0 → ``radius``.

    x = R s cos α, y = R s sin α, z = z0 + rise·s with α = 2π·turns·s, offset by start.
    """
    p0 = np.asarray(start, dtype=float)
    w = 2.0 * np.pi * turns

    def geom(s: Array) -> tuple[Array, Array, Array]:
        a = w * s
        c, sn = np.cos(a), np.sin(a)
        r = radius * s
        p = np.column_stack((r * c, r * sn, rise * s)) + p0
        dp = np.column_stack(
            (radius * c - r * w * sn, radius * sn + r * w * c, np.full_like(s, rise))
        )
        ddp = np.column_stack(
            (
                -2.0 * radius * w * sn - r * w * w * c,
                2.0 * radius * w * c - r * w * w * sn,
                np.zeros_like(s),
            )
        )
        return p, dp, ddp

    return geom


def elliptic_half_turn(a: float, b: float, rise: float) -> Geometry:
    """x = a sin πs, y = b cos πs, z = rise·s (FOEHN path E, B → C)."""

    def geom(s: Array) -> tuple[Array, Array, Array]:
        c, sn = np.cos(np.pi * s), np.sin(np.pi * s)
        p = np.column_stack((a * sn, b * c, rise * s))
        dp = np.column_stack((a * np.pi * c, -b * np.pi * sn, np.full_like(s, rise)))
        ddp = np.column_stack((-a * np.pi**2 * sn, -b * np.pi**2 * c, np.zeros_like(s)))
        return p, dp, ddp

    return geom


@dataclass(frozen=True)
class Sinusoids:
    """Three rotation sinusoids of one amplitude and frequency, phases 0, −120°, −240°."""

    amplitude: float  # rad
    frequency: float  # Hz
    fade: float  # s, C² envelope at both ends of the whole path

    def evaluate(self, t: Array, duration: float) -> tuple[Array, Array, Array]:
        w0 = 2.0 * np.pi * self.frequency
        ph = np.array([0.0, -2.0 * np.pi / 3.0, -4.0 * np.pi / 3.0])
        arg = w0 * t[:, None] + ph
        r = self.amplitude * np.sin(arg)
        rd = self.amplitude * w0 * np.cos(arg)
        rdd = -(w0**2) * r
        w, wd, wdd = envelope(t, duration, self.fade)
        w, wd, wdd = w[:, None], wd[:, None], wdd[:, None]
        return w * r, wd * r + w * rd, wdd * r + 2.0 * wd * rd + w * rdd


class CartesianPath:
    """A pose reference X_d(t) relative to home with analytic Ẋ_d and Ẍ_d."""

    name: str = "path"
    duration: float = 0.0

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        """X_d, Ẋ_d, Ẍ_d at the times ``t``, each (N, 6). Euler-angle rates, not twist."""
        raise NotImplementedError


class PiecewisePath(CartesianPath):
    """Key-point translation (minimum-jerk segments), repeated, plus rotation sinusoids."""

    def __init__(
        self,
        name: str,
        segments: list[tuple[float, Geometry]],
        rotations: Sinusoids | None,
        repeats: int = 1,
    ) -> None:
        if not segments:
            raise ValueError("a piecewise path needs at least one segment")
        if any(d <= 0.0 for d, _ in segments):
            raise ValueError(f"segment durations must be positive, got {[d for d, _ in segments]}")
        if repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {repeats}")
        self.name = name
        self._durations = np.array([d for d, _ in segments])
        self._geoms = [g for _, g in segments]
        self._starts = np.concatenate(([0.0], np.cumsum(self._durations)[:-1]))
        self.pass_duration = float(np.sum(self._durations))
        self.repeats = repeats
        self.duration = self.pass_duration * repeats
        self.rotations = rotations

    @property
    def boundaries(self) -> np.ndarray:
        """Times of every key point over the whole path (segment joins), s."""
        one = np.concatenate((self._starts, [self.pass_duration]))
        return np.unique(
            np.concatenate([one + i * self.pass_duration for i in range(self.repeats)])
        )

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        tc = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        n = tc.shape[0]
        X = np.zeros((n, 6))
        Xd = np.zeros((n, 6))
        Xdd = np.zeros((n, 6))
        # the last instant of a pass belongs to that pass (not to the next one at 0)
        tp = np.where(tc >= self.duration, self.pass_duration, np.mod(tc, self.pass_duration))
        idx = np.clip(np.searchsorted(self._starts, tp, side="right") - 1, 0, len(self._geoms) - 1)
        for i, geom in enumerate(self._geoms):
            m = idx == i
            if not np.any(m):
                continue
            T = self._durations[i]
            s, ds, dds = min_jerk((tp[m] - self._starts[i]) / T)
            p, dp, ddp = geom(s)
            sd = (ds / T)[:, None]
            sdd = (dds / T**2)[:, None]
            X[m, :3] = p
            Xd[m, :3] = dp * sd
            Xdd[m, :3] = ddp * sd**2 + dp * sdd
        if self.rotations is not None:
            r, rd, rdd = self.rotations.evaluate(tc, self.duration)
            X[:, 3:] = r
            Xd[:, 3:] = rd
            Xdd[:, 3:] = rdd
        return X, Xd, Xdd


class PeriodicPath(CartesianPath):
    """A smooth periodic pose g(t) (analytic derivatives) under a C² fade envelope."""

    def __init__(
        self,
        name: str,
        duration: float,
        fade: float,
        raw: Callable[[Array], tuple[Array, Array, Array]],
    ) -> None:
        self.name = name
        self.duration = duration
        self.fade = fade
        self._raw = raw
        envelope(np.zeros(1), duration, fade)  # validates fade against duration

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        tc = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        g, gd, gdd = self._raw(tc)
        w, wd, wdd = (a[:, None] for a in envelope(tc, self.duration, self.fade))
        return w * g, wd * g + w * gd, wdd * g + 2.0 * wd * gd + w * gdd


class RepeatedPath(CartesianPath):
    """``base`` played ``repeats`` times back to back (a soak keeps moving past one pass).

    X(t) = base(t − k·D) on pass k = 0 .. repeats−1 (D the base's duration); the last
    instant belongs to the last pass. The run configuration's ``reference_repeats`` picks
    the passes (:func:`hil.core.scenarios.passes_to_cover`, docs/design.md §4). A join is
    C² only where the base ends in the state it starts in (position, velocity,
    acceleration): every path of :data:`PATHS` starts and ends at home at rest, and a base
    that does not is refused.
    """

    def __init__(self, base: CartesianPath, repeats: int) -> None:
        if repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {repeats}")
        ends = base.evaluate(np.array([0.0, base.duration]))
        if any(np.max(np.abs(a[1] - a[0])) > 1e-12 for a in ends):
            raise ValueError(
                f"path {base.name} does not end in the state it starts in: its passes "
                "would not join C²"
            )
        self.base = base
        self.repeats = repeats
        self.name = f"{base.name}x{repeats}"
        self.duration = base.duration * repeats

    def evaluate(self, t: Array | float) -> tuple[Array, Array, Array]:
        tc = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        d = self.base.duration
        k = np.minimum(np.floor(tc / d), self.repeats - 1)
        return self.base.evaluate(np.clip(tc - k * d, 0.0, d))


def repeated(path: CartesianPath, repeats: int) -> CartesianPath:
    """``path`` itself for one pass (the reference of every run so far, unchanged), else
    a :class:`RepeatedPath`."""
    return path if repeats == 1 else RepeatedPath(path, repeats)


def _circle_raw(f: float, r: float, z_amp: float, rot_amp: float):
    w = 2.0 * np.pi * f
    wz = w / 2.0
    ph = np.array([0.0, -2.0 * np.pi / 3.0, -4.0 * np.pi / 3.0])

    def raw(t: Array) -> tuple[Array, Array, Array]:
        n = t.shape[0]
        g = np.zeros((n, 6))
        gd = np.zeros((n, 6))
        gdd = np.zeros((n, 6))
        s, c = np.sin(w * t), np.cos(w * t)
        g[:, 0], g[:, 1] = r * c, r * s
        gd[:, 0], gd[:, 1] = -r * w * s, r * w * c
        gdd[:, 0], gdd[:, 1] = -r * w * w * c, -r * w * w * s
        g[:, 2] = z_amp * np.sin(wz * t)
        gd[:, 2] = z_amp * wz * np.cos(wz * t)
        gdd[:, 2] = -(wz**2) * g[:, 2]
        arg = w * t[:, None] + ph
        g[:, 3:] = rot_amp * np.sin(arg)
        gd[:, 3:] = rot_amp * w * np.cos(arg)
        gdd[:, 3:] = -(w**2) * g[:, 3:]
        return g, gd, gdd

    return raw


def _helicoid_raw(f: float):
    w = 2.0 * np.pi * f
    wz = w / 8.0
    a = np.pi / 60.0

    def raw(t: Array) -> tuple[Array, Array, Array]:
        n = t.shape[0]
        g = np.zeros((n, 6))
        gd = np.zeros((n, 6))
        gdd = np.zeros((n, 6))
        s, c = np.sin(w * t), np.cos(w * t)
        g[:, 0], g[:, 1] = 0.02 * s, 0.02 * c
        gd[:, 0], gd[:, 1] = 0.02 * w * c, -0.02 * w * s
        gdd[:, 0], gdd[:, 1] = -0.02 * w * w * s, -0.02 * w * w * c
        cz = np.cos(wz * t)
        g[:, 2] = 0.01 - 0.02 * cz
        gd[:, 2] = 0.02 * wz * np.sin(wz * t)
        gdd[:, 2] = 0.02 * wz * wz * cz
        g[:, 3], g[:, 4] = a * s, a * c
        gd[:, 3], gd[:, 4] = a * w * c, -a * w * s
        gdd[:, 3], gdd[:, 4] = -a * w * w * s, -a * w * w * c
        return g, gd, gdd

    return raw


def mistral_path_s() -> PiecewisePath:
    """MISTRAL reference path S: A → B → spiral → C → D → A, 30 s, twice (60 s)."""
    A, B, C, D = (0.0, 0.0, 0.0), (0.0, 0.0, 0.05), (0.05, 0.0, 0.15), (0.0, 0.0, 0.10)
    return PiecewisePath(
        "mistral_path_s",
        [
            (3.0, line(A, B)),
            (18.0, conical_spiral(B, radius=0.05, turns=3.0, rise=C[2] - B[2])),
            (4.0, line(C, D)),
            (5.0, line(D, A)),
        ],
        Sinusoids(amplitude=np.deg2rad(3.0), frequency=0.25, fade=2.0),
        repeats=2,
    )


def mistral_circle(f: float, duration: float = 60.0, fade: float = 5.0) -> PeriodicPath:
    """MISTRAL high-dynamics horizontal circle at ``f`` Hz (docs/design.md §4 scenario 4)."""
    if f <= 0.0:
        raise ValueError(f"circle frequency must be positive, got {f}")
    return PeriodicPath(
        f"mistral_circle_{f:g}hz",
        duration,
        fade,
        _circle_raw(f, r=0.01, z_amp=0.01, rot_amp=np.deg2rad(2.0)),
    )


def foehn_path_e() -> PiecewisePath:
    """FOEHN path E: A → B → elliptic half turn → C → D → A, 50 s."""
    A, B, C, D = (0.0, 0.0, 0.0), (0.0, 0.06, 0.0), (0.0, -0.06, 0.10), (0.0, 0.0, 0.10)
    return PiecewisePath(
        "foehn_path_e",
        [
            (8.0, line(A, B)),
            (24.0, elliptic_half_turn(0.04, 0.06, 0.10)),
            (8.0, line(C, D)),
            (10.0, line(D, A)),
        ],
        Sinusoids(amplitude=np.deg2rad(3.0), frequency=0.3, fade=2.0),
    )


def foehn_helicoid(f: float, duration: float = 60.0, fade: float = 5.0) -> PeriodicPath:
    """FOEHN helicoid at ``f`` Hz with a 5 s fade-in/out (docs/design.md §4 scenario 3)."""
    if f <= 0.0:
        raise ValueError(f"helicoid frequency must be positive, got {f}")
    return PeriodicPath(f"foehn_helicoid_{f:g}hz", duration, fade, _helicoid_raw(f))


#: path name → factory (the names used in hil/presets/scenarios.toml)
PATHS: dict[str, Callable[[], CartesianPath]] = {
    "mistral_path_s": mistral_path_s,
    "mistral_circle_1hz": lambda: mistral_circle(1.0),
    "mistral_circle_1.4hz": lambda: mistral_circle(1.4),
    "mistral_circle_1.6hz": lambda: mistral_circle(1.6),
    "foehn_path_e": foehn_path_e,
    "foehn_helicoid_1.3hz": lambda: foehn_helicoid(1.3),
    "foehn_helicoid_1.6hz": lambda: foehn_helicoid(1.6),
}


def make_path(name: str) -> CartesianPath:
    """The path called ``name``; raises ValueError listing the known names."""
    try:
        factory = PATHS[name]
    except KeyError:
        raise ValueError(
            f"unknown path {name!r}; known paths: {', '.join(sorted(PATHS))}"
        ) from None
    return factory()
