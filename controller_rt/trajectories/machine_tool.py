"""Periodic point-to-point paths of the 2-DOF machine tool (docs/design.md §4), time- and
length-scalable.

A path is a closed polygon of key points of the platform centre (relative to home). Each
edge is a straight line travelled with a jerk-limited trapezoidal-acceleration ("double S")
profile that starts and ends at rest, then the platform dwells at the key point. The
profile's jerk is piecewise constant, so position is C², velocity and acceleration are
continuous and bounded by ``v_max`` and ``a_max`` (2 m/s², 134 mm/s for the published
machine). Trajectory 1 runs through irregularly placed key points, trajectory 2 round a
rectangle; both repeat with the period :attr:`PointToPointPath.duration`.

Similitude: the scaled trajectory is r_s(t) = λ_l r(t/λ_t) (so ṙ scales λ_l/λ_t and r̈
λ_l/λ_t²), sampled at the scaled control period, and the joint reference comes from the
scaled machine's inverse kinematics.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from controller_rt.controllers.base import ReferenceTable
from hil.core.robots.machine_tool import MachineToolParams, forward, inverse

logger = logging.getLogger(__name__)


def _accel_time(v: float, a: float, j: float) -> tuple[float, float]:
    """(T_a, T_j) of a rest-to-v phase under limits a, j."""
    if v * j >= a * a:
        tj = a / j
        return tj + v / a, tj
    tj = math.sqrt(v / j)
    return 2.0 * tj, tj


@dataclass(frozen=True)
class DoubleS:
    """Rest-to-rest jerk-limited profile over a distance ``length`` (m)."""

    length: float
    v_max: float
    a_max: float
    j_max: float

    def __post_init__(self) -> None:
        for name in ("length", "v_max", "a_max", "j_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DoubleS {name} = {v} must be finite and positive")

    def _plan(self) -> tuple[float, float, float]:
        """(peak velocity, T_a, T_v)."""
        ta, _ = _accel_time(self.v_max, self.a_max, self.j_max)
        tv = self.length / self.v_max - ta
        if tv >= 0:
            return self.v_max, ta, tv
        # v_max not reached: bisect the peak velocity v with distance v·T_a(v) = length
        lo, hi = 0.0, self.v_max
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid * _accel_time(mid, self.a_max, self.j_max)[0] > self.length:
                hi = mid
            else:
                lo = mid
        v = 0.5 * (lo + hi)
        return v, _accel_time(v, self.a_max, self.j_max)[0], 0.0

    def segments(self) -> list[tuple[float, float]]:
        """The seven (duration, jerk) pieces."""
        v, ta, tv = self._plan()
        _, tj = _accel_time(v, self.a_max, self.j_max)
        j = v / (tj * (ta - tj))  # jerk that reaches exactly v at T_a
        return [
            (tj, j), (ta - 2 * tj, 0.0), (tj, -j), (tv, 0.0),
            (tj, -j), (ta - 2 * tj, 0.0), (tj, j),
        ]  # fmt: skip

    @property
    def duration(self) -> float:
        return sum(d for d, _ in self.segments())

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, ṡ, s̈) at times t (clamped to [0, duration]); exact piecewise cubic."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, None)
        s = np.zeros_like(t)
        v = np.zeros_like(t)
        a = np.zeros_like(t)
        t0, s0, v0, a0 = 0.0, 0.0, 0.0, 0.0
        segs = self.segments()
        for idx, (d, j) in enumerate(segs):
            last = idx == len(segs) - 1
            m = (t >= t0) & ((t < t0 + d) | last)
            tau = np.minimum(t[m] - t0, d)
            s[m] = s0 + v0 * tau + a0 * tau**2 / 2 + j * tau**3 / 6
            v[m] = v0 + a0 * tau + j * tau**2 / 2
            a[m] = a0 + j * tau
            s0, v0, a0 = (
                s0 + v0 * d + a0 * d**2 / 2 + j * d**3 / 6,
                v0 + a0 * d + j * d**2 / 2,
                a0 + j * d,
            )
            t0 += d
        return s, v, a


@dataclass(frozen=True)
class PointToPointPath:
    """A closed polygon of key points (N, 2) in metres relative to home, travelled edge by edge."""

    points: np.ndarray
    v_max: float = 0.134
    a_max: float = 2.0
    j_max: float = 50.0
    dwell: float = 0.25

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"points must be (N >= 2, 2), got {pts.shape}")
        if self.dwell < 0:
            raise ValueError(f"dwell = {self.dwell} s must be >= 0")
        object.__setattr__(self, "points", pts)

    def _edges(self) -> list[tuple[np.ndarray, np.ndarray, DoubleS]]:
        pts = self.points
        out = []
        for i in range(len(pts)):
            p0, p1 = pts[i], pts[(i + 1) % len(pts)]
            length = float(np.linalg.norm(p1 - p0))
            if length == 0.0:
                raise ValueError(f"key points {i} and {(i + 1) % len(pts)} coincide")
            out.append(
                (p0, (p1 - p0) / length, DoubleS(length, self.v_max, self.a_max, self.j_max))
            )
        return out

    @property
    def duration(self) -> float:
        """The period: every edge's profile plus a dwell at every key point (s)."""
        return sum(prof.duration + self.dwell for _, _, prof in self._edges())

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, ṙ, r̈) each (N, 2) at times t (s), periodic. The dwell precedes each edge."""
        t = np.mod(np.asarray(t, dtype=float), self.duration)
        r = np.zeros((t.shape[0], 2))
        rd = np.zeros_like(r)
        rdd = np.zeros_like(r)
        t0 = 0.0
        for p0, u, prof in self._edges():
            d = prof.duration + self.dwell
            m = (t >= t0) & (t < t0 + d)
            s, sd, sdd = prof.sample(t[m] - t0 - self.dwell)
            r[m] = p0 + np.outer(s, u)
            rd[m] = np.outer(sd, u)
            rdd[m] = np.outer(sdd, u)
            t0 += d
        return r, rd, rdd


def path_from_preset(preset: dict, which: int) -> PointToPointPath:
    """Trajectory 1 (irregular key points) or 2 (rectangle) from a preset's [trajectory]."""
    if which not in (1, 2):
        raise ValueError(f"trajectory {which}: expected 1 or 2")
    tr = preset["trajectory"]
    return PointToPointPath(
        points=np.asarray(tr[f"path{which}"], dtype=float),
        v_max=float(tr["v_max"]),
        a_max=float(tr["a_max"]),
        j_max=float(tr["j_max"]),
        dwell=float(tr["dwell"]),
    )


def reference_table(
    path: PointToPointPath,
    robot: MachineToolParams,
    period: float,
    n_periods: float = 1.0,
    time_scale: float = 1.0,
    length_scale: float = 1.0,
) -> ReferenceTable:
    """Joint reference of ``robot`` for the path scaled by (λ_t, λ_l), sampled every ``period``.

    The path is given at full size; the scaled machine ``robot`` (already scaled by
    λ_l) follows r_s(t) = r_home + λ_l r(t/λ_t). ``pose`` holds the platform centre
    (x, y) in the first two columns and zeros elsewhere.
    """
    if not (period > 0 and time_scale > 0 and length_scale > 0 and n_periods > 0):
        raise ValueError(
            f"period {period}, n_periods {n_periods}, time_scale {time_scale}, "
            f"length_scale {length_scale} must all be positive"
        )
    n = round(n_periods * path.duration * time_scale / period)
    t = np.arange(n) * period
    r, rd, rdd = path.sample(t / time_scale)
    home = forward(robot, robot.home_q)
    r = home + length_scale * r
    rd = rd * (length_scale / time_scale)
    rdd = rdd * (length_scale / time_scale**2)
    q = inverse(robot, r)
    # closed-form derivatives of q_i = x − s_i, s_i = sqrt(l² − (y − y_i)²)
    qd = np.zeros_like(q)
    qdd = np.zeros_like(q)
    for i, y_i in enumerate((robot.c, -robot.c)):
        dy = r[:, 1] - y_i
        s_i = np.sqrt(robot.link_length**2 - dy**2)
        qd[:, i] = rd[:, 0] + dy * rd[:, 1] / s_i
        qdd[:, i] = (
            rdd[:, 0] + (rd[:, 1] ** 2 + dy * rdd[:, 1]) / s_i + dy**2 * rd[:, 1] ** 2 / s_i**3
        )
    pose = np.zeros((n, 6))
    pose[:, :2] = r
    return ReferenceTable(t=t, q=q, qdot=qd, qddot=qdd, pose=pose)
