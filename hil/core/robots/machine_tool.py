"""The 2-DOF parallel machine tool and the single-axis vertical lifting system (docs/design.md
§2.2).

This module owns the mechanism models shared by the plant (drive side), the controller and
trajectory code (controller side) and the similitude analysis: the parameter sets loaded
from a TOML preset, the closed-loop kinematics of the 2-DOF gantry, its Jacobian and
Jacobian derivative, and the joint-space dynamics.

Geometry. Two horizontal ball screws lie a distance ``d`` apart vertically (upper screw at
height +d/2, lower at −d/2). Slider i sits at q_i along the horizontal unit vector e_h and
carries a parallelogram link of length l_k to one end of a platform of width b; the
parallelograms keep the platform's orientation, so it only translates. With
c = (d − b)/2 the closed loop of docs/design.md §2.2 reads

    r = c e_v + q₁ e_h + l_k e_l1 = −c e_v + q₂ e_h + l_k e_l2,

r = (x, y) the platform centre (x along e_h, y along e_v, origin midway between the
screws). The working branch has the platform on the +e_h side of both sliders:
q_i = x − sqrt(l_k² − (y − y_i)²), y₁ = c, y₂ = −c. Moving both sliders together moves
the platform horizontally; moving them apart moves it vertically.

Dynamics. The moving platform (plus half of each link, a two-point lumping of the links)
is a point mass m_c: Cartesian M r̈ + C ṙ + f_g = f with M = m_c I₂, C = 0, f_g = m_c g e_v.
By virtual work f_q = J_qᵀ f, and r̈ = J_q q̈ + J̇_q q̇, so the joint-space model is

    M_q q̈ + h_q + f_gq + f_fric(q̇) = n τ,
    M_q = J_qᵀ M J_q + (m_j + n² J_m) I₂,  h_q = J_qᵀ M J̇_q q̇,  f_gq = J_qᵀ f_g,

with m_j the slider mass plus the other half of its link and n = 2π/q_d the screw ratio
(θ = n q, joint force = n · motor torque). docs/design.md §2.2 writes C_q = J_qᵀ C J_q, which drops
the J̇_q term that a configuration-dependent J_q produces even when C = 0 **(corrected)**.
The n² J_m term is the rotor inertia reflected through the screw (J_m θ̈ = K_t i − τ_o at the
motor level). Friction per screw is viscous plus a smooth Coulomb term,
f_fric = f_v q̇ + f_c tanh(q̇ / v_s), which has no discontinuity to chatter on.
"""

from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hil.presets import PRESET_DIR

logger = logging.getLogger(__name__)

FULL_PRESET = PRESET_DIR / "machine_tool_full.toml"


def _p(quantity: str) -> Any:
    """A dataclass field tagged with the physical quantity its similitude ratio follows."""
    return field(metadata={"quantity": quantity})


@dataclass(frozen=True)
class MachineToolParams:
    """Parameters of the 2-DOF machine tool, SI units. Field metadata names the quantity
    (see :mod:`hil.core.similitude`) so a scaled set can be derived field by field."""

    height: float = _p("length")  # overall frame height, informational (m)
    screw_spacing: float = _p("length")  # d (m)
    platform_width: float = _p("length")  # b (m)
    link_length: float = _p("length")  # l_k (m)
    home_q1: float = _p("length")  # joint position at home (m)
    home_q2: float = _p("length")
    platform_mass: float = _p("mass")  # kg
    link_mass: float = _p("mass")  # one parallelogram link, kg
    slider_mass: float = _p("mass")  # one slider/carriage, kg
    viscous: float = _p("viscous")  # f_v per screw, N·s/m (joint side)
    coulomb: float = _p("force")  # f_c per screw, N
    coulomb_velocity: float = _p("velocity")  # v_s of the tanh Coulomb term, m/s
    gravity: float = _p("acceleration")  # m/s²
    screw_lead: float = _p("screw_lead")  # q_d, m per motor revolution
    motor_inertia: float = _p("motor_inertia")  # J_m, kg·m²
    torque_constant: float = _p("torque_constant")  # K_t, N·m/A
    rated_torque: float = _p("torque")  # N·m
    max_torque: float = _p("torque")  # N·m
    substeps: int = _p("count")  # integrator substeps per servo period

    @property
    def c(self) -> float:
        """Half the vertical offset between the two link pivots, (d − b)/2 (m)."""
        return 0.5 * (self.screw_spacing - self.platform_width)

    @property
    def n(self) -> float:
        """Screw ratio n = 2π/q_d (rad/m)."""
        return 2.0 * math.pi / self.screw_lead

    @property
    def cart_mass(self) -> float:
        """m_c: platform plus half of each link (kg)."""
        return self.platform_mass + self.link_mass

    @property
    def joint_mass(self) -> float:
        """m_j + n² J_m: slider, half its link and the reflected rotor inertia (kg)."""
        return self.slider_mass + 0.5 * self.link_mass + self.n**2 * self.motor_inertia

    @property
    def home_q(self) -> np.ndarray:
        return np.array([self.home_q1, self.home_q2])


@dataclass(frozen=True)
class LiftingAxisParams:
    """The single vertical screw axis carrying a constant gravity load, SI units."""

    mass: float = _p("mass")  # moving mass (carriage plus load), kg
    home_q: float = _p("length")  # m
    viscous: float = _p("viscous")  # N·s/m
    coulomb: float = _p("force")  # N
    coulomb_velocity: float = _p("velocity")  # m/s
    gravity: float = _p("acceleration")  # m/s²
    screw_lead: float = _p("screw_lead")  # m
    motor_inertia: float = _p("motor_inertia")  # kg·m²
    torque_constant: float = _p("torque_constant")  # N·m/A
    rated_torque: float = _p("torque")  # N·m
    max_torque: float = _p("torque")  # N·m
    substeps: int = _p("count")

    @property
    def n(self) -> float:
        return 2.0 * math.pi / self.screw_lead

    @property
    def joint_mass(self) -> float:
        """Mass seen at the joint, load plus reflected rotor (kg)."""
        return self.mass + self.n**2 * self.motor_inertia


def quantity_of(params: MachineToolParams | LiftingAxisParams, name: str) -> str:
    """The similitude quantity a parameter field follows."""
    for f in fields(params):
        if f.name == name:
            return str(f.metadata["quantity"])
    raise KeyError(f"{type(params).__name__} has no field {name!r}")


def _build(cls: type, table: dict[str, Any], where: str) -> Any:
    names = {f.name for f in fields(cls)}
    missing = names - table.keys()
    extra = table.keys() - names
    if missing or extra:
        raise ValueError(
            f"preset section [{where}]: missing {sorted(missing)}, unknown {sorted(extra)}; "
            f"expected exactly {sorted(names)}"
        )
    values = {k: (int(v) if k == "substeps" else float(v)) for k, v in table.items()}
    obj = cls(**values)
    for k, v in values.items():
        if k not in ("home_q", "home_q1", "home_q2") and not v > 0:
            raise ValueError(f"preset section [{where}]: {k} = {v} must be positive")
    return obj


def load_preset(path: str | Path = FULL_PRESET) -> dict[str, Any]:
    """Load a machine-tool preset: returns the raw TOML tables plus built parameter sets
    under ``"machine_tool"`` (MachineToolParams) and ``"lifting_axis"`` (LiftingAxisParams)."""
    p = Path(path)
    with p.open("rb") as fh:
        raw = tomllib.load(fh)
    for section in ("machine_tool", "lifting_axis", "cascade", "trajectory", "similitude"):
        if section not in raw:
            raise ValueError(f"preset {p} lacks the [{section}] section")
    out = dict(raw)
    out["machine_tool"] = _build(MachineToolParams, raw["machine_tool"], "machine_tool")
    out["lifting_axis"] = _build(LiftingAxisParams, raw["lifting_axis"], "lifting_axis")
    geometry_check(out["machine_tool"])
    return out


def geometry_check(p: MachineToolParams) -> None:
    """Refuse a geometry whose home pose is unreachable."""
    if p.platform_width >= p.screw_spacing:
        raise ValueError(
            f"platform_width {p.platform_width} m must be below screw_spacing {p.screw_spacing} m"
        )
    forward(p, p.home_q)


# ---------------------------------------------------------------- kinematics (numpy API)


def forward(p: MachineToolParams, q: np.ndarray) -> np.ndarray:
    """Platform centre r = (x, y) from the slider positions (closed form, circle intersection)."""
    x, y = _fk(p.c, p.link_length, float(q[0]), float(q[1]))
    return np.array([x, y])


def inverse(p: MachineToolParams, r: np.ndarray) -> np.ndarray:
    """Slider positions for platform centre(s) r, shape (2,) or (N, 2)."""
    r = np.asarray(r, dtype=float)
    x, y = r[..., 0], r[..., 1]
    l2 = p.link_length**2
    s1 = l2 - (y - p.c) ** 2
    s2 = l2 - (y + p.c) ** 2
    if np.any(s1 <= 0) or np.any(s2 <= 0):
        raise ValueError(
            f"platform position outside the workspace: |y ∓ c| must stay below "
            f"l_k = {p.link_length} m (c = {p.c} m)"
        )
    return np.stack([x - np.sqrt(s1), x - np.sqrt(s2)], axis=-1)


def _fk(c: float, l: float, q1: float, q2: float) -> tuple[float, float]:
    dq = q2 - q1
    D = math.sqrt(dq * dq + 4.0 * c * c)
    h2 = l * l - 0.25 * D * D
    if h2 <= 0.0:
        raise ValueError(
            f"sliders at q = ({q1:.4f}, {q2:.4f}) m are too far apart for links of {l} m"
        )
    h = math.sqrt(h2)
    return 0.5 * (q1 + q2) + h * 2.0 * c / D, h * dq / D


def _a_matrix(p: MachineToolParams, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.array([[r[0] - q[0], r[1] - p.c], [r[0] - q[1], r[1] + p.c]])
    B = np.diag([r[0] - q[0], r[0] - q[1]])
    return A, B


def jacobian(p: MachineToolParams, q: np.ndarray) -> np.ndarray:
    """J_q = [∂r/∂q₁ ∂r/∂q₂] (ṙ = J_q q̇), from the constraint gradient A ṙ = B q̇."""
    r = forward(p, q)
    A, B = _a_matrix(p, q, r)
    return np.asarray(np.linalg.solve(A, B))


def jacobian_dot(p: MachineToolParams, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
    """dJ_q/dt along q̇: differentiating A J = B gives J̇ = A⁻¹(Ḃ − Ȧ J)."""
    r = forward(p, q)
    A, B = _a_matrix(p, q, r)
    J = np.linalg.solve(A, B)
    rd = J @ qdot
    Ad = np.array([[rd[0] - qdot[0], rd[1]], [rd[0] - qdot[1], rd[1]]])
    Bd = np.diag([rd[0] - qdot[0], rd[0] - qdot[1]])
    return np.asarray(np.linalg.solve(A, Bd - Ad @ J))


def joint_dynamics(
    p: MachineToolParams, q: np.ndarray, qdot: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M_q, h_q, f_gq): joint mass matrix (kg, rotor included), velocity term J_qᵀ M J̇_q q̇ and
    gravity J_qᵀ f_g (N)."""
    J = jacobian(p, q)
    Jd = jacobian_dot(p, q, qdot)
    Mc = p.cart_mass * np.eye(2)
    M_q = J.T @ Mc @ J + p.joint_mass * np.eye(2)
    h = J.T @ Mc @ (Jd @ qdot)
    f_g = np.array([0.0, p.cart_mass * p.gravity])
    return M_q, h, J.T @ f_g


def friction(
    viscous: float, coulomb: float, v_s: float, qdot: np.ndarray | float
) -> np.ndarray | float:
    """f_v q̇ + f_c tanh(q̇/v_s) (N): smooth Coulomb, no chatter at q̇ = 0."""
    return viscous * qdot + coulomb * np.tanh(np.asarray(qdot) / v_s)


def forward_dynamics(
    p: MachineToolParams, q: np.ndarray, qdot: np.ndarray, torque: np.ndarray
) -> np.ndarray:
    """q̈ from motor torques (N·m) with the numpy model (reference for the fast plant path)."""
    M_q, h, g_q = joint_dynamics(p, q, qdot)
    f = p.n * np.asarray(torque) - friction(p.viscous, p.coulomb, p.coulomb_velocity, qdot)
    return np.asarray(np.linalg.solve(M_q, f - h - g_q))


def gravity_torque(p: MachineToolParams, q: np.ndarray) -> np.ndarray:
    """Motor torques (N·m) that hold the mechanism still at q."""
    _, _, g_q = joint_dynamics(p, q, np.zeros(2))
    return g_q / p.n


def accel_fast(
    p: MachineToolParams,
    q1: float,
    q2: float,
    v1: float,
    v2: float,
    u1: float,
    u2: float,
    lock1: bool = False,
    lock2: bool = False,
) -> tuple[float, float]:
    """q̈ for joint forces u = n τ, in scalar floats (the plant's hot path).

    Same model as :func:`forward_dynamics`; a locked axis (brake) has q̈ = q̇ = 0 and the
    other axis moves with its own row of the mass matrix.
    """
    c = p.c
    x, y = _fk(c, p.link_length, q1, q2)
    a11, a12, a21, a22 = x - q1, y - c, x - q2, y + c
    det = a11 * a22 - a12 * a21
    b1, b2 = a11, a21
    J11, J12 = a22 * b1 / det, -a12 * b2 / det
    J21, J22 = -a21 * b1 / det, a11 * b2 / det
    xd = J11 * v1 + J12 * v2
    yd = J21 * v1 + J22 * v2
    w1 = (xd - v1) ** 2 + yd * yd
    w2 = (xd - v2) ** 2 + yd * yd
    # J̇ q̇ = −A⁻¹ w
    jd1 = -(a22 * w1 - a12 * w2) / det
    jd2 = -(-a21 * w1 + a11 * w2) / det
    mc, mj = p.cart_mass, p.joint_mass
    M11 = mc * (J11 * J11 + J21 * J21) + mj
    M12 = mc * (J11 * J12 + J21 * J22)
    M22 = mc * (J12 * J12 + J22 * J22) + mj
    fv, fc, vs, g = p.viscous, p.coulomb, p.coulomb_velocity, p.gravity
    r1 = u1 - fv * v1 - fc * math.tanh(v1 / vs) - mc * (J11 * jd1 + J21 * jd2) - mc * g * J21
    r2 = u2 - fv * v2 - fc * math.tanh(v2 / vs) - mc * (J12 * jd1 + J22 * jd2) - mc * g * J22
    if lock1 and lock2:
        return 0.0, 0.0
    if lock1:
        return 0.0, r2 / M22
    if lock2:
        return r1 / M11, 0.0
    dm = M11 * M22 - M12 * M12
    return (M22 * r1 - M12 * r2) / dm, (M11 * r2 - M12 * r1) / dm


def lifting_accel(p: LiftingAxisParams, v: float, u: float) -> float:
    """q̈ of the lifting axis for joint force u = n τ: (m + n²J_m) q̈ = u − f_fric − m g."""
    f = p.viscous * v + p.coulomb * math.tanh(v / p.coulomb_velocity)
    return (u - f - p.mass * p.gravity) / p.joint_mass
