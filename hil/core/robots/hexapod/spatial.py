"""Rotations and rigid-body spatial maths in base-frame twist coordinates
(docs/design.md §2.1): R = Rz(ψ)·Ry(θ)·Rx(φ), its Euler angles back, cross products, and
the rigid-body inertia M_p and bias C_pẋ + G_p in plain floats (numpy call overhead
dominates at this size).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# ---------------------------------------------------------------------------------------
# Small helpers (scalar math where numpy call overhead would dominate)


def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(ψ)·Ry(θ)·Rx(φ)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        (
            (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
            (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
            (-st, ct * sf, ct * cf),
        )
    )


def euler_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """(φ, θ, ψ) with R = Rz(ψ)Ry(θ)Rx(φ), θ in [−π/2, π/2]."""
    theta = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    phi = math.atan2(float(R[2, 1]), float(R[2, 2]))
    psi = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return phi, theta, psi


def skew(v: np.ndarray) -> np.ndarray:
    """Matrix of the cross product: skew(a) @ b == a × b."""
    return np.array(((0.0, -v[2], v[1]), (v[2], 0.0, -v[0]), (-v[1], v[0], 0.0)))


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (n, 3) arrays (faster than np.cross for small n)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty_like(a)
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array(
        (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
    )


def rigid_body_inertia(
    R: Sequence[float], m: float, d: Sequence[float], Ic: Sequence[Sequence[float]]
) -> tuple[np.ndarray, list[float], list[list[float]]]:
    """M_p of a rigid body in base-frame twist coordinates, in plain floats.

    Args:
        R: rotation matrix, row-major, 9 floats.
        m: mass (kg); d: centre of mass in the platform frame (m); Ic: inertia about
            the centre of mass in platform axes (3x3 nested).

    Returns:
        (M_p = [[m I, −m D], [m D, I_w − m D D]] (6,6), r = R d, I_w = R I_c Rᵀ).
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    rows = ((r00, r01, r02), (r10, r11, r12), (r20, r21, r22))
    dx, dy, dz = d
    rx = r00 * dx + r01 * dy + r02 * dz
    ry = r10 * dx + r11 * dy + r12 * dz
    rz = r20 * dx + r21 * dy + r22 * dz
    (c00, c01, c02), (c10, c11, c12), (c20, c21, c22) = Ic
    RI = [
        (a * c00 + b * c10 + c * c20, a * c01 + b * c11 + c * c21, a * c02 + b * c12 + c * c22)
        for a, b, c in rows
    ]
    Iw = [[u[0] * v[0] + u[1] * v[1] + u[2] * v[2] for v in rows] for u in RI]
    # I_w − m D D = I_w + m (‖r‖² I − r rᵀ)
    rr = rx * rx + ry * ry + rz * rz
    rv = (rx, ry, rz)
    K = [
        [Iw[i][j] + m * ((rr if i == j else 0.0) - rv[i] * rv[j]) for j in range(3)]
        for i in range(3)
    ]
    mrx, mry, mrz = m * rx, m * ry, m * rz
    Mp = np.array(
        (
            (m, 0.0, 0.0, 0.0, mrz, -mry),
            (0.0, m, 0.0, -mrz, 0.0, mrx),
            (0.0, 0.0, m, mry, -mrx, 0.0),
            (0.0, -mrz, mry, *K[0]),
            (mrz, 0.0, -mrx, *K[1]),
            (-mry, mrx, 0.0, *K[2]),
        )
    )
    return Mp, [rx, ry, rz], Iw


def rigid_body_bias(
    m: float, g: float, r: Sequence[float], Iw: Sequence[Sequence[float]], w: Sequence[float]
) -> list[float]:
    """C_pẋ + G_p of a rigid body (closed form, docs/design.md §2.1), in plain floats.

    C_pẋ = [m ω×(ω×r); ω×(I_w ω) + m r×(ω×(ω×r))], G_p = [m g e_z; m r × g e_z].
    """
    wx, wy, wz = w
    rx, ry, rz = r
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = Iw
    ax, ay, az = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
    bx, by, bz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax
    hx = i00 * wx + i01 * wy + i02 * wz
    hy = i10 * wx + i11 * wy + i12 * wz
    hz = i20 * wx + i21 * wy + i22 * wz
    mg = m * g
    return [
        m * bx,
        m * by,
        m * bz + mg,
        wy * hz - wz * hy + m * (ry * bz - rz * by) + ry * mg,
        wz * hx - wx * hz + m * (rz * bx - rx * bz) - rx * mg,
        wx * hy - wy * hx + m * (rx * by - ry * bx),
    ]


# ---------------------------------------------------------------------------------------
