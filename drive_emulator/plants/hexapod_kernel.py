"""The compiled hexapod plant period: the substep loop of ``HexapodPlant.step`` as one
numba kernel on preallocated arrays (docs/design.md §2.1, §9).

This module owns the numba side of the hexapod plant: the on-disk compile cache
location (:func:`cache_dir`), the array layouts the kernel reads and writes
(``C_*`` constants, ``S_*`` state slots) and the kernel itself, :func:`step_period`.
The arithmetic is the pure-Python plant's (``drive_emulator.plants.hexapod``), operation
for operation: the per-leg kinematics are the shared :func:`leg_state` /
:func:`leg_rates` of ``hil.core.robots.hexapod.kinematics`` compiled here, the mass
matrix and bias are ``rigid_body_inertia`` / ``rigid_body_bias`` written out in the same
order, and the 6x6 solve is a Cholesky factorisation as LAPACK's ``dposv``. The results
agree with the Python plant to rounding (the matrix products and the solve group their
sums differently from BLAS/LAPACK); tests/component/test_hexapod_kernel.py measures it.

Measurement noise is not drawn here: the plant draws it from its seeded numpy stream
after the kernel, exactly as the Python plant does.

The drive-side stage's arithmetic (:func:`torque_stage`, :func:`measure_stage`; the
wrapper is ``drive_emulator.plants.drive_side``, docs/design.md §2.4) is compiled here
too: :func:`step_period` runs the torque side inline before the substeps, and the Python
plant and the machine tool call the same compiled functions, so the stage is one piece
of code for every backend. The legs' swing (inertia and passive-joint friction) is the
shared ``leg_swing`` / ``swing_matrix`` of the kinematics module, compiled here.

Cache: numba writes compiled code next to the source unless ``NUMBA_CACHE_DIR`` says
otherwise; an installed package may not be writable, so if the variable is unset this
module sets it, before importing numba, to ``$XDG_CACHE_HOME/pkm-hil/numba`` (else
``~/.cache/pkm-hil/numba``), or a temporary directory if neither can be created.
numba does not invalidate a cached caller when a compiled callee's source changes
(here: kinematics.py), so the cache directory is named by a digest of both sources
(:func:`_source_key`): an edit of either compiles afresh into a new directory.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)


def _writable(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def _source_key() -> str:
    """A digest of the sources the compiled code depends on: this file and the shared leg
    functions it compiles. numba keys its cache on this file's path and time stamp only,
    so an edit of the leg functions would otherwise reuse stale machine code."""
    import hashlib

    here = Path(__file__).resolve()
    kin = here.parents[2] / "hil" / "core" / "robots" / "hexapod" / "kinematics.py"
    h = hashlib.sha256()
    for f in (here, kin):
        h.update(f.read_bytes() if f.exists() else f.name.encode())
    return h.hexdigest()[:12]


def _choose_cache_dir() -> str:
    """``NUMBA_CACHE_DIR`` if set, else the per-user cache (set in the environment), in a
    subdirectory named by :func:`_source_key`."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if given:
        return given
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    path = base / "pkm-hil" / "numba" / _source_key()
    if not _writable(path):
        path = Path(tempfile.gettempdir()) / f"pkm-hil-numba-{os.getuid()}"
        if not _writable(path):
            path = Path(tempfile.mkdtemp(prefix="pkm-hil-numba-"))
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    return str(path)


_CACHE_DIR = _choose_cache_dir()

import numba  # noqa: E402  (after NUMBA_CACHE_DIR is set)
import numpy as np  # noqa: E402

from hil.core.robots.hexapod.kinematics import (  # noqa: E402
    leg_rates,
    leg_state,
    leg_swing,
    leg_swing_rate2,
    swing_matrix,
)

_config = numba.config
if not getattr(_config, "CACHE_DIR", ""):  # numba was imported before the variable was set
    setattr(_config, "CACHE_DIR", _CACHE_DIR)  # noqa: B010  (numba's config has no stubs)


def cache_dir() -> str:
    """The directory numba caches the compiled plant in."""
    return str(getattr(_config, "CACHE_DIR", "") or _CACHE_DIR)


log.debug("numba cache directory: %s", cache_dir())


_leg_state = numba.njit(cache=True)(leg_state)
_leg_rates = numba.njit(cache=True)(leg_rates)
_leg_swing = numba.njit(cache=True)(leg_swing)
_leg_swing_rate2 = numba.njit(cache=True)(leg_swing_rate2)
_swing_matrix = numba.njit(cache=True)(swing_matrix)

# -- the drive-side stage (drive_emulator.plants.drive_side, docs/design.md §2.4) ----------
# constants per axis: k_α, force per torque, ripple and cogging phases
DS_ALPHA = 0
DS_FORCE = 1
DS_PHR = 2  # ripple phase
DS_PHC = 3  # cogging phase
DS_AXIS = 4  # floats per axis

# state per axis: current-loop torque, the last period's mean (applied) torque
DS_TAU = 0
DS_MEAN = 1
DS_STATE = 2


# -- constants array (float64): per-leg rows, then scalars ---------------------------------
C_LEGS = 0  # 6 x 8: A_x, A_y, B_x, B_y, f_v, F_c, F_st, φ
C_MR = 48  # reflected rotor mass m_r (kg)
C_IVR = 49  # 1 / regularisation velocity
C_IVS = 50  # 1 / Stribeck velocity
C_DIST = 51  # screw disturbance amplitude (N)
C_KA = 52  # k_α (rad/m)
C_KB = 53  # brake stiffness
C_DB = 54  # brake damping
C_KS = 55  # end-stop stiffness
C_DS = 56  # end-stop damping
C_QMIN = 57
C_QMAX = 58
C_M = 59  # composite moving mass (kg)
C_G = 60  # gravity (m/s²)
C_D = 61  # 3: centre of mass in platform axes
C_IC = 64  # 9: inertia about the centre of mass, platform axes, row-major
C_IKF = 73  # 1 / k_f
C_LI = 74  # leg swing inertia about the base joint (kg·m²)
C_JC = 75  # passive-joint Coulomb friction (N·m)
C_JV = 76  # passive-joint viscous friction (N·m·s/rad)
C_IJR = 77  # 1 / joint friction regularisation velocity (s/rad)
C_NQ = 78  # measurement noise σ on q (m)
C_NQD = 79  # measurement noise σ on q̇ (m/s)
C_SIZE = 80

# -- state array (float64) -------------------------------------------------------------------
S_P = 0  # 3: platform origin
S_R = 3  # 9: rotation, row-major
S_TW = 12  # 6: base-frame twist [v; ω]
S_WORK = 18  # 2: work of the motor forces, of friction/disturbance/brake (J)
S_QLOCK = 20  # 6: leg length where each brake engaged
S_BRON = 26  # 6: brake engaged in the previous period (0/1)
S_BRK = 32  # 6: brake requested for this period (0/1)
S_Q = 38  # 6: true leg lengths q = IK(X) after the step
S_QD = 44  # 6: true leg rates
S_QM = 50  # 6: measured leg lengths (q plus noise)
S_QDM = 56  # 6: measured leg rates
S_SIZE = 62

# -- flags -------------------------------------------------------------------------------------
F_STRIBECK = 1
F_REUSE = 2  # reuse_mass_matrix or reuse_kinematics
F_FREEZE = 4  # reuse_kinematics
F_TRACK = 8  # energy counters
F_JOINTS = 16  # leg swing inertia or passive-joint friction
F_STAGE = 32  # the drive-side stage's torque side shapes the torques first
F_NOISE = 64  # measured (q, q̇) = true + σ·z, z from the draws block

# -- scratch (float64) --------------------------------------------------------------------------
W_SIZE = 36 + 42 + 36 + 9 + 3 + 6 + 6 + 6 + 36 + 18 + 30 + 6 + 6 + 6 + 36 + 24 + 6 + 6


@numba.njit(cache=True)
def _unpack(st: np.ndarray):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """The state's R columns 0-1, P and twist as the locals every leg function takes."""
    return (
        st[S_R],
        st[S_R + 1],
        st[S_R + 3],
        st[S_R + 4],
        st[S_R + 6],
        st[S_R + 7],
        st[S_P],
        st[S_P + 1],
        st[S_P + 2],
        st[S_TW],
        st[S_TW + 1],
        st[S_TW + 2],
        st[S_TW + 3],
        st[S_TW + 4],
        st[S_TW + 5],
    )


@numba.njit(cache=True)
def _period_sin(a: float, b: float) -> float:  # pragma: no cover - compiled
    """Mean of sin(a + b·s) over s ∈ [0, 1]."""
    if abs(b) < 1e-6:
        return math.sin(a + 0.5 * b)
    return (math.cos(a) - math.cos(a + b)) / b


@numba.njit(cache=True)
def torque_stage(  # pragma: no cover - compiled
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

    ``p`` = [ω_c, r, N_r, A_c, N_c, D, δ, T, e^(−ω_c T), (1 − e^(−ω_c T))/(ω_c T)] (the
    last three a cache for the period T, refreshed when ``dt`` differs); ``hist``
    ((D + 2) × n) the commands of this and the previous periods, newest first."""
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
    if p[7] != dt:
        p[7] = dt
        p[8] = math.exp(-wc * dt) if wc > 0.0 else 0.0
        p[9] = (1.0 - p[8]) / (wc * dt) if wc > 0.0 else 0.0  # off: the command at once
    a = p[8]
    g = p[9]
    for i in range(n):
        u = hist[d, i]
        if frac > 0.0:
            u = (1.0 - frac) * u + frac * hist[d + 1, i]
        tau0 = st[DS_STATE * i + DS_TAU]
        mean = u + (tau0 - u) * g
        st[DS_STATE * i + DS_TAU] = u + (tau0 - u) * a
        o = DS_AXIS * i
        th = c[o + DS_ALPHA] * q[i]
        dth = c[o + DS_ALPHA] * qd[i] * dt
        if r > 0.0:
            mean = mean * (1.0 + r * _period_sin(nr * th + c[o + DS_PHR], nr * dth))
        if ac > 0.0:
            mean += ac * _period_sin(nc * th + c[o + DS_PHC], nc * dth)
        st[DS_STATE * i + DS_MEAN] = mean
        out[i] = mean


@numba.njit(cache=True)
def measure_stage(  # pragma: no cover - compiled
    q: np.ndarray, c: np.ndarray, st: np.ndarray, ik: float, counts: float, out: np.ndarray
) -> None:
    """q + F/k_ax (``ik`` = 1/k_ax, 0 = rigid), rounded to ``counts`` per revolution."""
    for i in range(q.shape[0]):
        o = DS_AXIS * i
        v = q[i] + ik * c[o + DS_FORCE] * st[DS_STATE * i + DS_MEAN]
        if counts > 0.0:
            step = 2.0 * math.pi / (counts * c[o + DS_ALPHA])
            v = round(v / step) * step
        out[i] = v


@numba.njit(cache=True)
def joints(st: np.ndarray, c: np.ndarray) -> None:  # pragma: no cover - compiled
    """(q, q̇) at the state into ``st[S_Q:]``, ``st[S_QD:]``: the plant's encoder side."""
    r00, r01, r10, r11, r20, r21, px, py, pz, vx, vy, vz, wx, wy, wz = _unpack(st)
    for i in range(6):
        o = C_LEGS + 8 * i
        leg = _leg_state(
            r00, r01, r10, r11, r20, r21, px, py, pz, c[o], c[o + 1], c[o + 2], c[o + 3]
        )
        bx, by, bz, lx, ly, lz, q = leg[0], leg[1], leg[2], leg[3], leg[4], leg[5], leg[6]
        st[S_Q + i] = q
        st[S_QD + i] = (
            lx * (vx + wy * bz - wz * by)
            + ly * (vy + wz * bx - wx * bz)
            + lz * (vz + wx * by - wy * bx)
        ) / q


@numba.njit(cache=True)
def add_noise(st: np.ndarray, c: np.ndarray, zb: np.ndarray, zi: int) -> None:  # pragma: no cover
    """Measured (q, q̇) = true + σ·z with the draws ``zb[zi]`` (12 standard normals of the
    plant's seeded stream, q's then q̇'s), as the Python plant."""
    nq = c[C_NQ]
    nqd = c[C_NQD]
    for i in range(6):
        st[S_QM + i] = st[S_Q + i] + nq * zb[zi, i]
        st[S_QDM + i] = st[S_QD + i] + nqd * zb[zi, 6 + i]


@numba.njit(cache=True)
def _mass_matrix(st: np.ndarray, c: np.ndarray, Mp: np.ndarray, r: np.ndarray, Iw: np.ndarray):  # type: ignore[no-untyped-def]  # pragma: no cover
    """``rigid_body_inertia`` of hil.core.robots.hexapod.spatial, same operation order."""
    r00 = st[S_R]
    r01 = st[S_R + 1]
    r02 = st[S_R + 2]
    r10 = st[S_R + 3]
    r11 = st[S_R + 4]
    r12 = st[S_R + 5]
    r20 = st[S_R + 6]
    r21 = st[S_R + 7]
    r22 = st[S_R + 8]
    m = c[C_M]
    dx = c[C_D]
    dy = c[C_D + 1]
    dz = c[C_D + 2]
    rx = r00 * dx + r01 * dy + r02 * dz
    ry = r10 * dx + r11 * dy + r12 * dz
    rz = r20 * dx + r21 * dy + r22 * dz
    r[0] = rx
    r[1] = ry
    r[2] = rz
    c00 = c[C_IC]
    c01 = c[C_IC + 1]
    c02 = c[C_IC + 2]
    c10 = c[C_IC + 3]
    c11 = c[C_IC + 4]
    c12 = c[C_IC + 5]
    c20 = c[C_IC + 6]
    c21 = c[C_IC + 7]
    c22 = c[C_IC + 8]
    RI = np.empty((3, 3))
    for i in range(3):
        a = st[S_R + 3 * i]
        b = st[S_R + 3 * i + 1]
        cc = st[S_R + 3 * i + 2]
        RI[i, 0] = a * c00 + b * c10 + cc * c20
        RI[i, 1] = a * c01 + b * c11 + cc * c21
        RI[i, 2] = a * c02 + b * c12 + cc * c22
    for i in range(3):
        for j in range(3):
            Iw[i, j] = (
                RI[i, 0] * st[S_R + 3 * j]
                + RI[i, 1] * st[S_R + 3 * j + 1]
                + RI[i, 2] * st[S_R + 3 * j + 2]
            )
    rr = rx * rx + ry * ry + rz * rz
    for i in range(6):
        for j in range(6):
            Mp[i, j] = 0.0
    for i in range(3):
        Mp[i, i] = m
        for j in range(3):
            Mp[3 + i, 3 + j] = Iw[i, j] + m * ((rr if i == j else 0.0) - r[i] * r[j])
    mrx = m * rx
    mry = m * ry
    mrz = m * rz
    Mp[0, 4] = mrz
    Mp[0, 5] = -mry
    Mp[1, 3] = -mrz
    Mp[1, 5] = mrx
    Mp[2, 3] = mry
    Mp[2, 4] = -mrx
    Mp[3, 1] = -mrz
    Mp[3, 2] = mry
    Mp[4, 0] = mrz
    Mp[4, 2] = -mrx
    Mp[5, 0] = -mry
    Mp[5, 1] = mrx


@numba.njit(cache=True)
def _bias(
    c: np.ndarray, r: np.ndarray, Iw: np.ndarray, wx: float, wy: float, wz: float, out: np.ndarray
) -> None:  # pragma: no cover
    """``rigid_body_bias`` (C_pẋ + G_p), same operation order."""
    m = c[C_M]
    g = c[C_G]
    rx = r[0]
    ry = r[1]
    rz = r[2]
    ax, ay, az = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
    bx, by, bz = wy * az - wz * ay, wz * ax - wx * az, wx * ay - wy * ax
    hx = Iw[0, 0] * wx + Iw[0, 1] * wy + Iw[0, 2] * wz
    hy = Iw[1, 0] * wx + Iw[1, 1] * wy + Iw[1, 2] * wz
    hz = Iw[2, 0] * wx + Iw[2, 1] * wy + Iw[2, 2] * wz
    mg = m * g
    out[0] = m * bx
    out[1] = m * by
    out[2] = m * bz + mg
    out[3] = wy * hz - wz * hy + m * (ry * bz - rz * by) + ry * mg
    out[4] = wz * hx - wx * hz + m * (rz * bx - rx * bz) - rx * mg
    out[5] = wx * hy - wy * hx + m * (rx * by - ry * bx)


@numba.njit(cache=True)
def _cholesky_solve(A: np.ndarray, b: np.ndarray, x: np.ndarray) -> int:  # pragma: no cover
    """Solve A x = b for symmetric positive definite A (lower triangle, A overwritten
    by its factor); returns 0, or k + 1 when the leading minor of order k + 1 is not
    positive (LAPACK ``dposv``'s ``info``)."""
    n = 6
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return j + 1
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / d
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= A[i, k] * x[k]
        x[i] = t / A[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= A[k, i] * x[k]
        x[i] = t / A[i, i]
    return 0


@numba.njit(cache=True)
def _advance(st: np.ndarray, h: float) -> None:  # pragma: no cover
    """P += h v, R ← exp(h ω̂) R (Rodrigues), as ``HexapodPlant._advance``."""
    vx = st[S_TW]
    vy = st[S_TW + 1]
    vz = st[S_TW + 2]
    wx = st[S_TW + 3]
    wy = st[S_TW + 4]
    wz = st[S_TW + 5]
    st[S_P] += h * vx
    st[S_P + 1] += h * vy
    st[S_P + 2] += h * vz
    th = h * math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-15:
        return
    s = math.sin(th) / th * h
    cc = (1.0 - math.cos(th)) / (th * th) * h * h
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    e00 = 1.0 - cc * (yy + zz)
    e11 = 1.0 - cc * (xx + zz)
    e22 = 1.0 - cc * (xx + yy)
    e01 = -s * wz + cc * wx * wy
    e10 = s * wz + cc * wx * wy
    e02 = s * wy + cc * wx * wz
    e20 = -s * wy + cc * wx * wz
    e12 = -s * wx + cc * wy * wz
    e21 = s * wx + cc * wy * wz
    r00 = st[S_R]
    r01 = st[S_R + 1]
    r02 = st[S_R + 2]
    r10 = st[S_R + 3]
    r11 = st[S_R + 4]
    r12 = st[S_R + 5]
    r20 = st[S_R + 6]
    r21 = st[S_R + 7]
    r22 = st[S_R + 8]
    st[S_R] = e00 * r00 + e01 * r10 + e02 * r20
    st[S_R + 1] = e00 * r01 + e01 * r11 + e02 * r21
    st[S_R + 2] = e00 * r02 + e01 * r12 + e02 * r22
    st[S_R + 3] = e10 * r00 + e11 * r10 + e12 * r20
    st[S_R + 4] = e10 * r01 + e11 * r11 + e12 * r21
    st[S_R + 5] = e10 * r02 + e11 * r12 + e12 * r22
    st[S_R + 6] = e20 * r00 + e21 * r10 + e22 * r20
    st[S_R + 7] = e20 * r01 + e21 * r11 + e22 * r21
    st[S_R + 8] = e20 * r02 + e21 * r12 + e22 * r22


@numba.njit(cache=True)
def step_period(  # pragma: no cover - compiled
    st: np.ndarray,
    c: np.ndarray,
    wk: np.ndarray,
    torques: np.ndarray,
    ext: np.ndarray,
    dt: float,
    n: int,
    flags: int,
    ds_c: np.ndarray,
    ds_st: np.ndarray,
    ds_hist: np.ndarray,
    ds_p: np.ndarray,
    applied: np.ndarray,
    zb: np.ndarray,
    zrow: int,
) -> int:
    """One servo period of ``n`` substeps under ``torques`` (N·m) held constant.

    ``st`` is the state (``S_*`` slots; ``st[S_BRK:]`` the brakes requested for this
    period), ``c`` the constants (``C_*``), ``wk`` scratch of ``W_SIZE`` floats, ``ext``
    the external leg forces (N). With ``F_STAGE`` the torques first pass the drive-side
    stage (:func:`torque_stage` on ``ds_*``, the mean torque into ``applied``) at the
    period's start joints. With ``F_NOISE`` the measured joints get the draws ``zb[zrow]``
    (:func:`add_noise`) in the same call. Returns 0; −1 if a leg force is not finite
    (nothing changed); or the ``dposv``-style ``info`` of a step matrix that is not
    positive (the state is then partly advanced, as the Python plant's would be).
    """
    h = dt / n
    ikf = c[C_IKF]
    F = wk[0:6]
    for i in range(6):
        F[i] = torques[i] * ikf + ext[i]
        if not math.isfinite(F[i]):
            return -1
    if (flags & F_STAGE) != 0:
        torque_stage(
            torques, st[S_Q : S_Q + 6], st[S_QD : S_QD + 6], ds_c, ds_st, ds_hist, ds_p, dt, applied
        )
        for i in range(6):
            F[i] = applied[i] * ikf + ext[i]
    for i in range(6):
        on = st[S_BRK + i] != 0.0
        if on and st[S_BRON + i] == 0.0:
            st[S_QLOCK + i] = st[S_Q + i]
        st[S_BRON + i] = 1.0 if on else 0.0
    kbh = c[C_KB] * h + c[C_DB]
    kb = c[C_KB]
    ks = c[C_KS]
    ksh = ks * h + c[C_DS]
    qmin = c[C_QMIN]
    qmax = c[C_QMAX]
    mr = c[C_MR]
    ivr = c[C_IVR]
    ivs = c[C_IVS]
    stribeck = (flags & F_STRIBECK) != 0
    dist = c[C_DIST]
    ka = c[C_KA]
    reuse = (flags & F_REUSE) != 0
    freeze = (flags & F_FREEZE) != 0
    track = (flags & F_TRACK) != 0
    J = wk[6:42].reshape((6, 6))
    Z = wk[42:84].reshape((6, 7))
    Mp = wk[84:120].reshape((6, 6))
    Iw = wk[120:129].reshape((3, 3))
    r = wk[129:132]
    bias = wk[132:138]
    qs_k = wk[138:144]
    jds_k = wk[144:150]
    A = wk[150:186].reshape((6, 6))
    rhs = wk[186:192]
    rec = wk[192:222].reshape((6, 5))
    dtw = wk[222:228]
    qdn = wk[228:234]
    acc = wk[246:262]  # leg_swing's sums
    bq = wk[282:306].reshape((6, 4))  # b = R B_i (base frame) and q of the first substep
    cjs = wk[306:312]
    kaps = wk[240:246]
    fqs = wk[262:268]
    joints_on = (flags & F_JOINTS) != 0
    li = c[C_LI]
    jc = c[C_JC]
    jv = c[C_JV]
    ijr = c[C_IJR]
    for k in range(n):
        frozen = freeze and k > 0
        if k == 0 or not reuse:
            _mass_matrix(st, c, Mp, r, Iw)
        r00, r01, r10, r11, r20, r21, px, py, pz, vx, vy, vz, wx, wy, wz = _unpack(st)
        if joints_on:
            for a in range(16):
                acc[a] = 0.0
        for i in range(6):
            o = C_LEGS + 8 * i
            fv = c[o + 4]
            fc = c[o + 5]
            fst = c[o + 6]
            ph = c[o + 7]
            if frozen:
                sx = J[i, 0]
                sy = J[i, 1]
                sz = J[i, 2]
                cx = J[i, 3]
                cy = J[i, 4]
                cz = J[i, 5]
                qd = sx * vx + sy * vy + sz * vz + cx * wx + cy * wy + cz * wz
                q = qs_k[i] + h * qd
                qs_k[i] = q
                jd = jds_k[i]
            else:
                bx, by, bz, _lx, _ly, _lz, q, iq, sx, sy, sz, cx, cy, cz = _leg_state(
                    r00, r01, r10, r11, r20, r21, px, py, pz, c[o], c[o + 1], c[o + 2], c[o + 3]
                )
                qd, jd = _leg_rates(bx, by, bz, iq, sx, sy, sz, vx, vy, vz, wx, wy, wz)
                J[i, 0] = sx
                J[i, 1] = sy
                J[i, 2] = sz
                J[i, 3] = cx
                J[i, 4] = cy
                J[i, 5] = cz
                qs_k[i] = q
                jds_k[i] = jd
                bq[i, 0] = bx
                bq[i, 1] = by
                bq[i, 2] = bz
            if joints_on:
                cjs[i], kaps[i], fqs[i] = _leg_swing(
                    bq[i, 0], bq[i, 1], bq[i, 2], q, qd,
                    vx, vy, vz, wx, wy, wz, li, jc, jv, ijr, h, acc,
                )  # fmt: skip
                bq[i, 3] = q
            level = fc
            if stribeck:
                x = qd * ivs
                level += (fst - fc) * math.exp(-x * x)
            y = qd * ivr
            cf = fv + (level * ivr * math.tanh(y) / y if abs(y) > 1e-8 else level * ivr)
            fi = F[i] - mr * jd
            if dist > 0.0:
                fi -= dist * math.sin(ka * q + ph)
            if st[S_BRON + i] != 0.0:
                cf += kbh
                fi -= kb * (q - st[S_QLOCK + i])
            if q < qmin:
                cf += ksh
                fi -= ks * (q - qmin)
            elif q > qmax:
                cf += ksh
                fi -= ks * (q - qmax)
            wi = mr + h * cf
            zi = h * (fi - cf * qd)
            if joints_on:  # the j jᵀ part of the leg's swing (leg_swing)
                wi -= kaps[i]
                zi += fqs[i]
            Z[i, 0] = wi * sx
            Z[i, 1] = wi * sy
            Z[i, 2] = wi * sz
            Z[i, 3] = wi * cx
            Z[i, 4] = wi * cy
            Z[i, 5] = wi * cz
            Z[i, 6] = zi
            if track:
                rec[i, 0] = cf
                rec[i, 1] = fi
                rec[i, 2] = jd
                rec[i, 3] = qd
                rec[i, 4] = F[i]
        _bias(c, r, Iw, wx, wy, wz, bias)
        # A = M_p + Jᵀ W J, rhs = Jᵀ h (f − c q̇) − h (C_pẋ + G_p)
        for a in range(6):
            for b in range(6):
                s = 0.0
                for i in range(6):
                    s += J[i, a] * Z[i, b]
                A[a, b] = Mp[a, b] + s
            s = 0.0
            for i in range(6):
                s += J[i, a] * Z[i, 6]
            rhs[a] = s - h * bias[a]
        if joints_on:
            _swing_matrix(acc, A, rhs)
        info = _cholesky_solve(A, rhs, dtw)
        if info != 0:
            return info
        for a in range(6):
            st[S_TW + a] += dtw[a]
        if track:
            for i in range(6):
                s = 0.0
                for a in range(6):
                    s += J[i, a] * st[S_TW + a]
                qdn[i] = s
            for i in range(6):
                qn = qdn[i]
                st[S_WORK] += h * rec[i, 4] * qn
                st[S_WORK + 1] += h * qn * (rec[i, 0] * qn + rec[i, 4] - mr * rec[i, 2] - rec[i, 1])
            if joints_on:
                vx, vy, vz, wx, wy, wz = _unpack(st)[9:]
                for i in range(6):
                    w2 = _leg_swing_rate2(
                        bq[i, 0], bq[i, 1], bq[i, 2], bq[i, 3], qdn[i], vx, vy, vz, wx, wy, wz
                    )
                    st[S_WORK + 1] += h * cjs[i] * w2
        _advance(st, h)
    joints(st, c)
    if (flags & F_NOISE) != 0:
        add_noise(st, c, zb, zrow)
    return 0
