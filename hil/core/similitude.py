"""Similitude laws of the machine tool and its scaled model, and the discrete-loop roots
(docs/design.md §7).

This module owns three things.

1. **Dimensional analysis of the mechanics.** Every mechanical parameter has exponents of
   length L, mass M and time T (:data:`DIMENSIONS`). With the same material (λ_ρ = 1) and
   the same gravity (λ_g = 1) the base ratios are λ_L = λ_l, λ_M = λ_ρ λ_l³ and, since g is
   L T⁻², λ_T = (λ_l/λ_g)^0.5; a quantity L^a M^b T^c then scales as λ_L^a λ_M^b λ_T^c
   (mass λ_l³, force λ_l³, velocity λ_l^0.5, acceleration 1, inertia λ_l⁵, viscous
   coefficient λ_l^2.5).

2. **The control-side law system.** The laws of docs/design.md §7 (plus the coupling θ = n q,
   f_q = n τ_o and the discrete condition λ_T = λ_t) are monomial equations between ratios,
   i.e. linear equations between their logarithms (:data:`LAWS`). Given enough known
   ratios (:func:`solve_laws`), the system is solved by least squares on the logarithms
   and then *checked*: a rank deficit means free ratios (named in the error), a non-zero
   residual means the known ratios contradict a law (named in the error). Every law is
   also dimensionally homogeneous in (L, M, T, current), which
   :func:`law_dimension_residuals` verifies. Direct scaling fixes q = λ_l, t = λ_t,
   f_q = λ_force, K_t = λ_Kt and the screw ratio n; the screw lead is a length of the
   machine ("geometry shape identical"), so by default λ_n = 1/λ_l (then motor angles are
   identical, λ_θ = 1). An LPE experiment i keeps the physical scaled model (so its rotor
   inertia ratio λ_Jm is fixed) and imposes its own time ratio ⁱλ_t; f_q then follows the
   inertia scale λ_M λ_l/ⁱλ_t² while gravity and Coulomb friction still scale as λ_M: that
   is the distortion the LPE extrapolates out.

3. **The discrete closed loop** of one linearised axis (J_tot θ̈ = τ − b θ̇, motor side)
   with the cascade P–PI of docs/design.md §3 and the one-cycle torque delay of the wire (§1.4),
   ZOH-discretised exactly: its characteristic polynomial (from the state matrix and,
   independently, from the transfer functions) and the largest root modulus as a function
   of the control period, so that the period mismatch and its stability limit are computed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from hil.core.robots.machine_tool import LiftingAxisParams, MachineToolParams, joint_dynamics

logger = logging.getLogger(__name__)

# --------------------------------------------------------------- 1. mechanical dimensions

#: (L, M, T) exponents of the mechanical quantities the plant parameters follow.
DIMENSIONS: dict[str, tuple[float, float, float]] = {
    "length": (1, 0, 0),
    "mass": (0, 1, 0),
    "time": (0, 0, 1),
    "velocity": (1, 0, -1),
    "acceleration": (1, 0, -2),
    "force": (1, 1, -2),
    "viscous": (0, 1, -1),  # N·s/m
    "inertia": (2, 1, 0),  # kg·m² (a body's inertia tensor)
    "density": (-3, 1, 0),
    "count": (0, 0, 0),
}


def mechanical_ratio(
    quantity: str, lam_l: float, lam_rho: float = 1.0, lam_g: float = 1.0
) -> float:
    """λ of a mechanical quantity from its (L, M, T) exponents under λ_ρ, λ_g (default 1)."""
    if quantity not in DIMENSIONS:
        raise KeyError(f"unknown mechanical quantity {quantity!r}; known: {sorted(DIMENSIONS)}")
    a, b, c = DIMENSIONS[quantity]
    lam_L = lam_l
    lam_M = lam_rho * lam_l**3
    lam_T = math.sqrt(lam_l / lam_g)
    return float(lam_L**a * lam_M**b * lam_T**c)


# ------------------------------------------------------------------ 2. the law system

#: Ratio variables of the law system and their (L, M, T, I) dimensions; angles are
#: dimensionless, I is electric current.
VARIABLES: dict[str, tuple[float, float, float, float]] = {
    "q": (1, 0, 0, 0),  # joint position
    "t": (0, 0, 1, 0),  # time
    "fq": (1, 1, -2, 0),  # joint (screw) force
    "n": (-1, 0, 0, 0),  # screw ratio, rad/m
    "theta": (0, 0, 0, 0),  # motor angle
    "theta_c": (0, 0, 0, 0),  # commanded motor angle
    "theta_dot": (0, 0, -1, 0),
    "theta_ddot": (0, 0, -2, 0),
    "tau": (2, 1, -2, 0),  # motor torque
    "tau_o": (2, 1, -2, 0),  # load torque at the motor
    "i": (0, 0, 0, 1),  # current
    "Kt": (2, 1, -2, -1),  # N·m/A
    "Jm": (2, 1, 0, 0),  # rotor inertia
    "Kp": (0, 0, -1, 0),  # 1/s
    "Kv": (0, 0, 1, 1),  # A·s/rad
    "Iv": (0, 0, 0, 1),  # A/rad
    "Kvff": (0, 0, 0, 0),
    "T": (0, 0, 1, 0),  # control period
}

#: Each law as {variable: exponent} with Π λ_var^exp = 1 (docs/design.md §7, in order).
LAWS: dict[str, dict[str, float]] = {
    "θc·Kvff = t·θ̇": {"theta_c": 1, "Kvff": 1, "t": -1, "theta_dot": -1},
    "θc·Kp = θ̇": {"theta_c": 1, "Kp": 1, "theta_dot": -1},
    "i·Kt = τ": {"i": 1, "Kt": 1, "tau": -1},
    "τo = τ": {"tau_o": 1, "tau": -1},
    "θ̇·Iv·t = i": {"theta_dot": 1, "Iv": 1, "t": 1, "i": -1},
    "θ̇·Kv = i": {"theta_dot": 1, "Kv": 1, "i": -1},
    "Jm·θ̈ = τ": {"Jm": 1, "theta_ddot": 1, "tau": -1},
    "t·θ̈ = θ̇": {"t": 1, "theta_ddot": 1, "theta_dot": -1},
    "t·θ̇ = θ": {"t": 1, "theta_dot": 1, "theta": -1},
    "θc = θ": {"theta_c": 1, "theta": -1},
    "n·q = θ": {"n": 1, "q": 1, "theta": -1},
    "fq = n·τo": {"fq": 1, "n": -1, "tau_o": -1},
    "T = t (discrete roots)": {"T": 1, "t": -1},
}


def law_dimension_residuals() -> dict[str, np.ndarray]:
    """Per law, Σ exp · dim(var) over (L, M, T, I); all zero iff every law is homogeneous."""
    out = {}
    for name, law in LAWS.items():
        acc = np.zeros(4)
        for var, e in law.items():
            acc += e * np.asarray(VARIABLES[var], dtype=float)
        out[name] = acc
    return out


def solve_laws(known: dict[str, float], tol: float = 1e-9) -> dict[str, float]:
    """Solve the law system for every ratio given the ``known`` ones.

    Raises:
        ValueError: naming the free ratios if the system is underdetermined, or the
            violated law if the known ratios are inconsistent with the laws.
    """
    names = list(VARIABLES)
    idx = {v: k for k, v in enumerate(names)}
    for v, val in known.items():
        if v not in idx:
            raise KeyError(f"unknown ratio {v!r}; known variables: {names}")
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"ratio {v} = {val} must be finite and positive")
    rows, rhs, labels = [], [], []
    for name, law in LAWS.items():
        row = np.zeros(len(names))
        for var, e in law.items():
            row[idx[var]] = e
        rows.append(row)
        rhs.append(0.0)
        labels.append(name)
    for v, val in known.items():
        row = np.zeros(len(names))
        row[idx[v]] = 1.0
        rows.append(row)
        rhs.append(math.log(val))
        labels.append(f"{v} given")
    A = np.array(rows)
    b = np.array(rhs)
    rank = int(np.linalg.matrix_rank(A))
    if rank < len(names):
        null = scipy.linalg.null_space(A)
        free = [names[k] for k in range(len(names)) if np.any(np.abs(null[k]) > 1e-9)]
        raise ValueError(
            f"law system underdetermined (rank {rank} < {len(names)}): fix one more of {free}"
        )
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    res = A @ x - b
    bad = [(labels[k], float(res[k])) for k in range(len(res)) if abs(res[k]) > tol]
    if bad:
        raise ValueError(f"known ratios contradict the laws (log residuals): {bad}")
    return {v: float(math.exp(x[idx[v]])) for v in names}


def law_exponents(known: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """Every ratio as a monomial of symbolic inputs, e.g. λ_Kv = λ_l^a λ_Kt^b λ_n^c.

    ``known`` gives each fixed variable as exponents of the inputs, e.g.
    ``{"q": {"l": 1}, "t": {"l": 0.5}, "fq": {"l": 3}, "Kt": {"Kt": 1}, "n": {"n": 1}}``.
    The system is linear in the logarithms, so the exponents of input x are the solution
    with log x = 1 and every other input's log = 0.
    """
    inputs = sorted({k for mono in known.values() for k in mono})
    out: dict[str, dict[str, float]] = {v: {} for v in VARIABLES}
    for inp in inputs:
        sol = solve_laws({v: math.exp(mono.get(inp, 0.0)) for v, mono in known.items()})
        for v, val in sol.items():
            out[v][inp] = math.log(val)
    return out


# ------------------------------------------------------------- scaled setups (plant side)


@dataclass(frozen=True)
class GainSet:
    """Cascade gains (motor side): K_p 1/s, K_v A·s/rad, I_v A/rad, K_vff dimensionless."""

    kp: float
    kv: float
    iv: float
    kvff: float


@dataclass(frozen=True)
class ScaledSetup:
    """Everything a scaled run needs, derived by the laws from a full-size preset.

    ``lam_t`` is this run's time ratio; ``lam_t_direct`` = λ_l^0.5 the plant's own one;
    ``mismatch`` = lam_t/lam_t_direct (m_i of the LPE). ``ratios`` holds every λ of the
    law system for this run. ``period`` is the control period, ``time_scale`` and
    ``length_scale`` the trajectory scaling (r_s(t) = λ_l r(t/λ_t)).
    """

    lam_l: float
    lam_kt: float
    lam_n: float
    lam_t: float
    lam_t_direct: float
    mismatch: float
    ratios: dict[str, float]
    machine_tool: MachineToolParams
    lifting_axis: LiftingAxisParams
    gains: GainSet
    period: float
    time_scale: float
    length_scale: float


def _scale_params(params: Any, ratio_of: dict[str, float]) -> Any:
    changes = {}
    for f in fields(params):
        q = str(f.metadata["quantity"])
        if q == "count":
            continue
        if q not in ratio_of:
            raise KeyError(f"no similitude ratio for quantity {q!r} of field {f.name}")
        changes[f.name] = getattr(params, f.name) * ratio_of[q]
    return replace(params, **changes)


def plant_ratios(lam_l: float, lam_kt: float, lam_n: float) -> dict[str, float]:
    """Ratios of every plant-parameter quantity for the physical scaled model (direct laws)."""
    lam_t0 = math.sqrt(lam_l)
    direct = solve_laws(
        {"q": lam_l, "t": lam_t0, "fq": mechanical_ratio("force", lam_l), "Kt": lam_kt, "n": lam_n}
    )
    out = {q: mechanical_ratio(q, lam_l) for q in DIMENSIONS}
    out.update(
        screw_lead=1.0 / lam_n,
        motor_inertia=direct["Jm"],
        torque_constant=lam_kt,
        torque=direct["tau"],
    )
    return out


def derive_scaled(
    preset: dict[str, Any],
    lam_l: float,
    lam_kt: float,
    lam_t: float | None = None,
    lam_n: float | None = None,
    gains: GainSet | None = None,
    full_period: float | None = None,
) -> ScaledSetup:
    """The scaled plant, motor, gains, period and trajectory scaling for one run.

    Args:
        preset: a loaded full-size preset (:func:`hil.core.robots.machine_tool.load_preset`).
        lam_l: length ratio λ_l.
        lam_kt: torque-constant ratio of the scaled motor λ_Kt.
        lam_t: time ratio of this run; default λ_l^0.5 (direct similitude). Any other value
            is an LPE experiment: the physical scaled model is kept, the controller and the
            trajectory follow ``lam_t``, the control period is ``lam_t · full_period``.
        lam_n: screw-ratio ratio; default 1/λ_l (the screw lead is a machine length).
        gains: full-size gain group; default the preset's [cascade] (kp, kv, iv, kvff).
        full_period: full-size control period; default the preset's [cascade] period.
    """
    for name, v in (("lam_l", lam_l), ("lam_kt", lam_kt)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v} must be finite and positive")
    lam_t0 = math.sqrt(lam_l)
    lam_t = lam_t0 if lam_t is None else float(lam_t)
    lam_n = 1.0 / lam_l if lam_n is None else float(lam_n)
    if not (math.isfinite(lam_t) and lam_t > 0):
        raise ValueError(f"lam_t = {lam_t} must be finite and positive")
    pr = plant_ratios(lam_l, lam_kt, lam_n)
    # the physical model fixes J_m; this run's time ratio fixes the control side
    ratios = solve_laws(
        {"q": lam_l, "t": lam_t, "Jm": pr["motor_inertia"], "Kt": lam_kt, "n": lam_n}
    )
    casc = preset["cascade"]
    g = gains or GainSet(
        kp=float(casc["kp"]), kv=float(casc["kv"]), iv=float(casc["iv"]), kvff=float(casc["kvff"])
    )
    T_full = float(casc["period"]) if full_period is None else float(full_period)
    return ScaledSetup(
        lam_l=lam_l,
        lam_kt=lam_kt,
        lam_n=lam_n,
        lam_t=lam_t,
        lam_t_direct=lam_t0,
        mismatch=lam_t / lam_t0,
        ratios=ratios,
        machine_tool=_scale_params(preset["machine_tool"], pr),
        lifting_axis=_scale_params(preset["lifting_axis"], pr),
        gains=GainSet(
            kp=g.kp * ratios["Kp"],
            kv=g.kv * ratios["Kv"],
            iv=g.iv * ratios["Iv"],
            kvff=g.kvff * ratios["Kvff"],
        ),
        period=T_full * ratios["T"],
        time_scale=lam_t,
        length_scale=lam_l,
    )


# ---------------------------------------------------------------- 3. discrete loop roots


@dataclass(frozen=True)
class LinearAxis:
    """One axis linearised on the motor side: J θ̈ = K_t i − b θ̇ (J kg·m², b N·m·s/rad)."""

    inertia: float
    damping: float
    torque_constant: float


def lifting_linear_axis(p: LiftingAxisParams, velocity: float | None = None) -> LinearAxis:
    """The lifting axis moving at ``velocity`` (m/s): viscous plus the Coulomb slope there.

    The default (None) is a moving axis far from v = 0, where tanh' ≈ 0: only viscous
    damping. Gravity is a constant load and does not enter the roots.
    """
    b = p.viscous
    if velocity is not None:
        b += p.coulomb / p.coulomb_velocity / math.cosh(velocity / p.coulomb_velocity) ** 2
    return LinearAxis(p.motor_inertia + p.mass / p.n**2, b / p.n**2, p.torque_constant)


def machine_tool_linear_axis(p: MachineToolParams, axis: int = 0) -> LinearAxis:
    """Axis ``axis`` of the 2-DOF machine at home, its diagonal mass (coupling neglected)."""
    M, _, _ = joint_dynamics(p, p.home_q, np.zeros(2))
    return LinearAxis(float(M[axis, axis]) / p.n**2, p.viscous / p.n**2, p.torque_constant)


def _zoh(axis: LinearAxis, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of J θ̈ = τ − b θ̇ (closed form of expm)."""
    J, b = axis.inertia, axis.damping
    a = b / J
    if a * T < 1e-8:  # undamped limit, avoids 0/0
        Phi = np.array([[1.0, T], [0.0, 1.0]])
        return Phi, np.array([T * T / (2.0 * J), T / J])
    x = a * T
    one_m_ea = -math.expm1(-x)
    # x − (1 − e^{−x}) cancels for small x: use its series there
    if x < 1e-2:
        x_m = x * x * (1 / 2 - x * (1 / 6 - x * (1 / 24 - x * (1 / 120 - x / 720))))
    else:
        x_m = x - one_m_ea
    Phi = np.array([[1.0, one_m_ea / a], [0.0, 1.0 - one_m_ea]])
    G = np.array([x_m / a / b, one_m_ea / b])
    return Phi, G


def cascade_closed_loop_matrix(axis: LinearAxis, gains: GainSet, T: float) -> np.ndarray:
    """State matrix of plant + cascade P–PI + one-cycle delay, state
    [θ_k, θ̇_k, θ_{k−1}, s_{k−1}, τ applied in cycle k] (reference zero)."""
    if not T > 0:
        raise ValueError(f"control period T = {T} must be positive")
    Phi, G = _zoh(axis, T)
    ce = np.array([-gains.kp - 1.0 / T, 0.0, 1.0 / T, 0.0, 0.0])  # velocity error e_k
    cs = ce + np.array([0.0, 0.0, 0.0, 1.0, 0.0])  # s_k = s_{k−1} + e_k
    ctau = axis.torque_constant * (gains.kv * ce + T * gains.iv * cs)
    A = np.zeros((5, 5))
    A[0, :2], A[0, 4] = Phi[0], G[0]
    A[1, :2], A[1, 4] = Phi[1], G[1]
    A[2, 0] = 1.0
    A[3] = cs
    A[4] = ctau
    return A


def cascade_char_poly(axis: LinearAxis, gains: GainSet, T: float) -> np.ndarray:
    """Monic characteristic polynomial det(zI − A_cl), highest power first (degree 5)."""
    return np.real(np.poly(cascade_closed_loop_matrix(axis, gains, T)))


def cascade_char_poly_tf(axis: LinearAxis, gains: GainSet, T: float) -> np.ndarray:
    """The same polynomial from the transfer functions, monic.

    1 + z⁻¹ K_t G_v(z) (K_p + D(z)) P(z) = 0 with P(z) = (b₁z + b₀)/((z − 1)(z − a)) the ZOH
    plant θ/τ, G_v = ((K_v + T I_v) z − K_v)/(z − 1), K_p + D = ((K_p T + 1) z − 1)/(T z).
    """
    Phi, G = _zoh(axis, T)
    a = Phi[1, 1]
    # θ(z)/τ(z) = C (zI − Φ)⁻¹ Γ with C = [1, 0]: numerator z Γ₀ + (Φ₀₁Γ₁ − Φ₁₁Γ₀)
    num_p = np.array([G[0], Phi[0, 1] * G[1] - Phi[1, 1] * G[0]])
    den_p = np.polymul([1.0, -1.0], [1.0, -a])
    gv_num = np.array([gains.kv + T * gains.iv, -gains.kv])
    pd_num = np.array([gains.kp * T + 1.0, -1.0])
    # z · (z − 1) · T z · den_p + K_t · gv_num · pd_num · num_p
    lhs = np.polymul(np.polymul([1.0, 0.0], [1.0, -1.0]), np.polymul([T, 0.0], den_p))
    rhs = axis.torque_constant * np.polymul(np.polymul(gv_num, pd_num), num_p)
    poly = np.polyadd(lhs, rhs)
    return np.asarray(poly / poly[0])


def cascade_root_modulus(axis: LinearAxis, gains: GainSet, T: float) -> float:
    """Largest modulus of the closed-loop roots; > 1 means the loop diverges."""
    return float(np.max(np.abs(np.linalg.eigvals(cascade_closed_loop_matrix(axis, gains, T)))))


def critical_period(
    axis: LinearAxis, gains: GainSet, t_min: float = 1e-6, t_max: float = 0.1, n_grid: int = 200
) -> float:
    """Smallest control period at which the largest root modulus reaches 1.

    Scans a log grid for the first sign change of ρ(T) − 1, then refines with Brent's method.
    Raises ValueError if the loop is unstable at ``t_min`` or stable up to ``t_max``.
    """
    grid = np.geomspace(t_min, t_max, n_grid)
    f = np.array([cascade_root_modulus(axis, gains, T) - 1.0 for T in grid])
    if f[0] >= 0:
        raise ValueError(f"loop unstable already at T = {t_min} s (ρ = {f[0] + 1:.4f})")
    idx = np.nonzero(f >= 0)[0]
    if idx.size == 0:
        raise ValueError(f"loop stable for every period up to {t_max} s")
    k = int(idx[0])
    return float(
        scipy.optimize.brentq(
            lambda T: cascade_root_modulus(axis, gains, T) - 1.0, grid[k - 1], grid[k], xtol=1e-12
        )
    )


def mismatch_level(achievable_period: float, full_period: float, lam_t: float) -> float:
    """λ̂_T / λ_T: the achievable period ratio over the time ratio the roots require."""
    return achievable_period / full_period / lam_t
