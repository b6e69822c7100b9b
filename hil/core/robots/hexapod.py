"""Gough-Stewart hexapod model: presets, kinematics and dynamics (docs/design.md §2.1).

This module owns the *nominal* model of the MISTRAL and FOEHN hexapods that both sides
share: the controllers use it for feedforward and computed torque, the drive emulator's
true plant (``drive_emulator.plants.hexapod``) builds on its geometry and adds the
effects the controllers do not know.

Conventions (docs/design.md §2.1):

* pose ``X = [x, y, z, φ, θ, ψ]`` of the platform frame in the base frame, with
  ``R = Rz(ψ)·Ry(θ)·Rx(φ)``; the home pose is ``[0, 0, h, 0, 0, 0]``;
* twist ``ẋ = [v; ω]`` in the base frame, ``v = Ṗ`` (velocity of the platform frame's
  origin), ``ω = E(η)·η̇``;
* joint coordinates ``q`` are leg lengths (m); ``q̇ = J·ẋ`` with row i of J equal to
  ``[S_iᵀ, ((R·B_i) × S_i)ᵀ]``;
* platform dynamics ``F_p = M_p ẍ + C_p ẋ + G_p`` with ``ẍ = d(ẋ)/dt`` in the same
  mixed base-frame coordinates; joint-space model (corrected) in motor torque (N·m):
  ``M q̈ + C q̇ + G + Γ_f = Γ``.

The platform terms are computed with Pinocchio (a free-flyer carrying the platform and
payload bodies); ``platform_terms_closed_form`` is the closed form of docs/design.md §2.1, used to
check
Pinocchio in tests and available as a faster backend.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from hil.presets import PRESET_DIR

logger = logging.getLogger(__name__)

# Direct LAPACK calls: np.linalg's per-call overhead is several µs at 6x6 (MACHINE-NOTES).
_dgetrf = lapack.dgetrf
_dgetri = lapack.dgetri
_dgetrs = lapack.dgetrs
_dgecon = lapack.dgecon

PRESET_NAMES = ("mistral", "foehn")


class SingularPoseError(RuntimeError):
    """The Jacobian is (near) singular at the pose, or forward kinematics diverged."""


class PresetError(ValueError):
    """A preset file is missing a field or has a value outside what is allowed."""


# ---------------------------------------------------------------------------------------
# Parameters and presets


@dataclass(frozen=True)
class Body:
    """A rigid body fixed to the platform (payload, lumped leg mass).

    Attributes:
        mass: kg, >= 0.
        com: centre of mass in the platform frame, m, shape (3,).
        inertia: inertia about the body's own centre of mass, expressed in the platform
            frame axes, kg·m², symmetric positive semi-definite (3, 3).
    """

    mass: float
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def __post_init__(self) -> None:
        com = np.asarray(self.com, dtype=float).reshape(-1)
        inertia = np.asarray(self.inertia, dtype=float)
        if not math.isfinite(self.mass) or self.mass < 0.0:
            raise ValueError(f"Body.mass={self.mass!r}: must be a finite number >= 0 kg")
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ValueError(f"Body.com={self.com!r}: must be 3 finite numbers (m)")
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T, atol=1e-12):
            raise ValueError(f"Body.inertia={self.inertia!r}: must be a symmetric 3x3 (kg·m²)")
        if np.linalg.eigvalsh(inertia).min() < -1e-12:
            raise ValueError(f"Body.inertia={self.inertia!r}: must be positive semi-definite")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)

    @staticmethod
    def point(mass: float, com: Sequence[float] = (0.0, 0.0, 0.0)) -> Body:
        """A point mass at ``com`` (platform frame)."""
        return Body(mass, np.asarray(com, dtype=float), np.zeros((3, 3)))


def composite_body(bodies: Sequence[Body]) -> Body:
    """One rigid body equivalent to ``bodies`` rigidly joined (parallel-axis theorem)."""
    m = sum(b.mass for b in bodies)
    if m <= 0.0:
        raise ValueError("composite_body: total mass must be > 0")
    c = sum((b.mass * b.com for b in bodies), np.zeros(3)) / m
    inertia = np.zeros((3, 3))
    for b in bodies:
        r = b.com - c
        inertia += b.inertia + b.mass * (float(r @ r) * np.eye(3) - np.outer(r, r))
    return Body(m, c, inertia)


@dataclass(frozen=True)
class TruePlantDefaults:
    """Defaults of the true-plant effects (all assumed; documented in the preset files).

    Every effect can be switched off: a zero amplitude / error / mass disables it.
    """

    substeps: int
    leg_mass: float
    leg_mass_platform_fraction: float
    friction_error: float
    stribeck: bool
    stiction_ratio: float
    stribeck_velocity: float
    regularisation_velocity: float
    screw_disturbance: float
    noise_q: float
    noise_qdot: float
    brake_stiffness: float
    brake_damping: float
    end_stop_stiffness: float
    end_stop_damping: float
    reuse_mass_matrix: bool
    reuse_kinematics: bool


@dataclass(frozen=True)
class HexapodParams:
    """Every number of one hexapod (docs/design.md §2.1 table and geometry). SI units."""

    name: str
    gravity: float
    # platform
    platform_mass: float
    platform_inertia: tuple[float, float, float]
    platform_com: tuple[float, float, float]
    payload_capacity: float
    # actuators
    motor_inertia: float
    viscous_friction: float
    dry_friction: float
    k_f: float
    k_alpha: float
    max_torque: float
    rated_torque: float
    max_speed_rpm: float
    encoder_counts_per_rev: int
    friction_smoothing_velocity: float
    servo_rate_hz: float
    # geometry
    base_radius: float
    platform_radius: float
    home_height: float
    base_half_angle_deg: float
    platform_half_angle_deg: float
    leg_min: float
    leg_max: float
    cond_limit: float
    plant: TruePlantDefaults

    @property
    def base_joints(self) -> np.ndarray:
        """A_i in the base frame, (6, 3): azimuths 120k ∓ base_half_angle."""
        return _joint_ring(self.base_radius, self.base_half_angle_deg)

    @property
    def platform_joints(self) -> np.ndarray:
        """B_i in the platform frame, (6, 3): azimuths 120k ∓ platform_half_angle.

        Leg 2k joins A at 120k − 8° to B at 120k − 48°, leg 2k+1 joins 120k + 8° to
        120k + 48°: each base joint goes to its nearest platform joint, and the two legs
        of a base pair splay to two different platform pairs.
        """
        return _joint_ring(self.platform_radius, self.platform_half_angle_deg)

    @property
    def platform_body(self) -> Body:
        """The bare platform as a rigid body."""
        return Body(self.platform_mass, np.array(self.platform_com), np.diag(self.platform_inertia))

    @property
    def max_speed(self) -> float:
        """Motor speed limit, rad/s."""
        return self.max_speed_rpm * 2.0 * math.pi / 60.0

    @property
    def max_leg_speed(self) -> float:
        """Leg speed at the motor speed limit, m/s."""
        return self.max_speed / self.k_alpha


def _joint_ring(radius: float, half_angle_deg: float) -> np.ndarray:
    pts = np.zeros((6, 3))
    for k in range(3):
        for j, sgn in enumerate((-1.0, 1.0)):
            a = math.radians(120.0 * k + sgn * half_angle_deg)
            pts[2 * k + j] = (radius * math.cos(a), radius * math.sin(a), 0.0)
    return pts


# Preset schema: key -> (kind, constraint). Kinds: "pos" (> 0), "nonneg" (>= 0),
# "frac" ([0, 1]), "vec3pos", "vec3", "int_pos", "bool", "str", "angle" (0 < a < 60).
_SCHEMA: dict[str, dict[str, str]] = {
    "": {"kind": "kind", "name": "str", "description": "str", "gravity": "pos"},
    "platform": {
        "mass": "pos",
        "inertia": "vec3pos",
        "com_offset": "vec3",
        "payload_capacity": "pos",
    },
    "actuator": {
        "motor_inertia": "pos",
        "viscous_friction": "nonneg",
        "dry_friction": "nonneg",
        "k_f": "pos",
        "k_alpha": "pos",
        "max_torque": "pos",
        "rated_torque": "pos",
        "max_speed_rpm": "pos",
        "encoder_counts_per_rev": "int_pos",
        "friction_smoothing_velocity": "pos",
        "servo_rate_hz": "pos",
    },
    "geometry": {
        "base_radius": "pos",
        "platform_radius": "pos",
        "home_height": "pos",
        "base_half_angle_deg": "angle",
        "platform_half_angle_deg": "angle",
        "leg_min": "pos",
        "leg_max": "pos",
        "cond_limit": "pos",
    },
    "plant": {
        "substeps": "int_pos",
        "leg_mass": "nonneg",
        "leg_mass_platform_fraction": "frac",
        "friction_error": "frac",
        "stribeck": "bool",
        "stiction_ratio": "pos",
        "stribeck_velocity": "pos",
        "regularisation_velocity": "pos",
        "screw_disturbance": "nonneg",
        "noise_q": "nonneg",
        "noise_qdot": "nonneg",
        "brake_stiffness": "pos",
        "brake_damping": "nonneg",
        "end_stop_stiffness": "pos",
        "end_stop_damping": "nonneg",
        "reuse_mass_matrix": "bool",
        "reuse_kinematics": "bool",
    },
}

_KIND_TEXT = {
    "pos": "a finite number > 0",
    "nonneg": "a finite number >= 0",
    "frac": "a number in [0, 1]",
    "vec3pos": "a list of 3 numbers > 0",
    "vec3": "a list of 3 finite numbers",
    "int_pos": "an integer >= 1",
    "bool": "true or false",
    "str": "a string",
    "angle": "an angle in degrees, 0 < a < 60",
    "kind": '"hexapod"',
}


def _check(path: str, value: Any, kind: str) -> Any:
    def bad() -> PresetError:
        return PresetError(f"preset field {path} = {value!r}: must be {_KIND_TEXT[kind]}")

    def num(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    if kind == "str":
        if not isinstance(value, str):
            raise bad()
        return value
    if kind == "kind":
        if value != "hexapod":
            raise bad()
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise bad()
        return value
    if kind == "int_pos":
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise bad()
        return value
    if kind in ("vec3", "vec3pos"):
        if not isinstance(value, list) or len(value) != 3 or not all(num(v) for v in value):
            raise bad()
        if kind == "vec3pos" and min(value) <= 0:
            raise bad()
        return tuple(float(v) for v in value)
    if not num(value):
        raise bad()
    v = float(value)
    ok = {
        "pos": v > 0,
        "nonneg": v >= 0,
        "frac": 0 <= v <= 1,
        "angle": 0 < v < 60,
    }[kind]
    if not ok:
        raise bad()
    return v


def _parse(raw: Mapping[str, Any], source: str) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section, keys in _SCHEMA.items():
        table = raw if section == "" else raw.get(section)
        if not isinstance(table, Mapping):
            raise PresetError(f"{source}: missing table [{section}]")
        allowed = set(keys) | ({s for s in _SCHEMA if s} if section == "" else set())
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise PresetError(
                f"{source}: unknown field(s) {unknown} in [{section or 'top level'}]; "
                f"allowed: {sorted(allowed)}"
            )
        out[section] = {}
        for key, kind in keys.items():
            path = key if section == "" else f"{section}.{key}"
            if key not in table:
                raise PresetError(f"{source}: missing field {path} ({_KIND_TEXT[kind]})")
            out[section][key] = _check(path, table[key], kind)
    return out


def load_hexapod_preset(name_or_path: str | Path) -> HexapodParams:
    """Load a hexapod preset by name ("mistral", "foehn") or from a TOML file path.

    Raises:
        PresetError: unknown name, missing or unknown field, or a value out of range;
            the message names the field, the value and what is allowed.
    """
    p = Path(name_or_path)
    if p.suffix != ".toml":
        name = str(name_or_path).lower()
        if name not in PRESET_NAMES:
            raise PresetError(
                f"unknown hexapod preset {name_or_path!r}: allowed names are "
                f"{list(PRESET_NAMES)} or a path to a .toml file"
            )
        p = PRESET_DIR / f"{name}.toml"
    if not p.is_file():
        raise PresetError(f"hexapod preset file {p} does not exist")
    with p.open("rb") as f:
        try:
            raw = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise PresetError(f"{p}: not valid TOML: {exc}") from exc
    d = _parse(raw, str(p))
    top, pl, ac, ge, tp = d[""], d["platform"], d["actuator"], d["geometry"], d["plant"]
    if ac["rated_torque"] > ac["max_torque"]:
        raise PresetError(
            f"{p}: actuator.rated_torque = {ac['rated_torque']} must not exceed "
            f"actuator.max_torque = {ac['max_torque']}"
        )
    home_leg = float(
        np.linalg.norm(
            _joint_ring(ge["platform_radius"], ge["platform_half_angle_deg"])[0]
            + (0.0, 0.0, ge["home_height"])
            - _joint_ring(ge["base_radius"], ge["base_half_angle_deg"])[0]
        )
    )
    if not ge["leg_min"] < home_leg < ge["leg_max"]:
        raise PresetError(
            f"{p}: the home leg length {home_leg:.4f} m must lie strictly between "
            f"geometry.leg_min = {ge['leg_min']} and geometry.leg_max = {ge['leg_max']}"
        )
    return HexapodParams(
        name=top["name"],
        gravity=top["gravity"],
        platform_mass=pl["mass"],
        platform_inertia=pl["inertia"],
        platform_com=pl["com_offset"],
        payload_capacity=pl["payload_capacity"],
        motor_inertia=ac["motor_inertia"],
        viscous_friction=ac["viscous_friction"],
        dry_friction=ac["dry_friction"],
        k_f=ac["k_f"],
        k_alpha=ac["k_alpha"],
        max_torque=ac["max_torque"],
        rated_torque=ac["rated_torque"],
        max_speed_rpm=ac["max_speed_rpm"],
        encoder_counts_per_rev=ac["encoder_counts_per_rev"],
        friction_smoothing_velocity=ac["friction_smoothing_velocity"],
        servo_rate_hz=ac["servo_rate_hz"],
        base_radius=ge["base_radius"],
        platform_radius=ge["platform_radius"],
        home_height=ge["home_height"],
        base_half_angle_deg=ge["base_half_angle_deg"],
        platform_half_angle_deg=ge["platform_half_angle_deg"],
        leg_min=ge["leg_min"],
        leg_max=ge["leg_max"],
        cond_limit=ge["cond_limit"],
        plant=TruePlantDefaults(**tp),
    )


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
# The model


class HexapodModel:
    """Nominal kinematics and dynamics of one hexapod with known payload bodies.

    Args:
        params: the preset (see :func:`load_hexapod_preset`).
        payloads: rigid bodies fixed to the platform that the model knows about.
        backend: "pinocchio" (default, docs/design.md §2.1) or "closed_form" for the platform terms
            used by :meth:`joint_dynamics`; both agree to round-off (tested).
        platform_joint_order: leg i joins A_i to platform joint ``order[i]`` of the
            preset ring (default identity); for studying other leg pairings.

    All methods are pure (no state changes) and allocate only their small results.
    """

    def __init__(
        self,
        params: HexapodParams,
        payloads: Sequence[Body] = (),
        backend: str = "pinocchio",
        platform_joint_order: Sequence[int] | None = None,
    ) -> None:
        if backend not in ("pinocchio", "closed_form"):
            raise ValueError(f"backend={backend!r}: allowed 'pinocchio' or 'closed_form'")
        self.params = params
        self.payloads: tuple[Body, ...] = tuple(payloads)
        self.backend = backend
        self.A = params.base_joints
        self.B = params.platform_joints
        if platform_joint_order is not None:
            order = list(platform_joint_order)
            if sorted(order) != list(range(6)):
                raise ValueError(f"platform_joint_order={order}: must be a permutation of 0..5")
            self.B = self.B[order]
        self._A_l = self.A.tolist()
        self._B_l = self.B.tolist()
        self.k_f = params.k_f
        self.k_alpha = params.k_alpha
        self.rotor = params.k_alpha * params.motor_inertia  # N·m per (m/s²) of leg accel
        self.g = params.gravity
        self.cond_limit = params.cond_limit
        self._fv = params.k_f * params.viscous_friction
        self._fs = params.k_f * params.dry_friction
        self._veps = params.friction_smoothing_velocity
        self.body = composite_body((params.platform_body, *self.payloads))
        self._body_com_l = self.body.com.tolist()
        self._body_inertia_l = self.body.inertia.tolist()
        self._rotor_I = self.rotor * np.eye(6)
        # G_p = g·M_p[:, 2] holds for the rigid body with gravity along −z
        self._gravity_from_mass = True
        self._build_pinocchio()

    # -- construction --------------------------------------------------------------------
    def _build_pinocchio(self) -> None:
        model = pin.Model()
        model.gravity = pin.Motion(np.array([0.0, 0.0, -self.g, 0.0, 0.0, 0.0]))
        jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "platform")
        for b in (self.params.platform_body, *self.payloads):
            if b.mass > 0.0:
                model.appendBodyToJoint(
                    jid, pin.Inertia(b.mass, b.com, b.inertia), pin.SE3.Identity()
                )
        self._pin_model = model
        self._pin_data = model.createData()
        self._pin_q = np.zeros(7)
        self._zero3 = np.zeros(3)

    def with_payloads(self, payloads: Sequence[Body]) -> HexapodModel:
        """A copy of this model carrying other payload bodies."""
        return HexapodModel(self.params, payloads, self.backend)

    # -- kinematics ----------------------------------------------------------------------
    def home_pose(self) -> np.ndarray:
        """[0, 0, h, 0, 0, 0]."""
        return np.array([0.0, 0.0, self.params.home_height, 0.0, 0.0, 0.0])

    def _legs(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, b = R·B_i (6,3), S (6,3), q (6,))."""
        R = rotation(X[3], X[4], X[5])
        b = self.B @ R.T
        L = b + (X[:3] - self.A)
        q = np.sqrt((L * L).sum(axis=1))
        return R, b, L / q[:, None], q

    def _kin(
        self, X: np.ndarray, twist: np.ndarray | None, Rm: np.ndarray | None = None
    ) -> tuple[list[float], list[list[float]], list[float]]:
        """(q, J rows, J̇ẋ) in plain floats, one pass over the legs.

        Numpy call overhead dominates at this size, so the per-leg arithmetic is scalar.
        ``twist=None`` skips J̇ẋ (returned empty).
        """
        R = (rotation(X[3], X[4], X[5]) if Rm is None else Rm).tolist()
        (r00, r01, _), (r10, r11, _), (r20, r21, _) = R
        px, py, pz = float(X[0]), float(X[1]), float(X[2])
        if twist is not None:
            vx, vy, vz, wx, wy, wz = (float(v) for v in twist)
        qs: list[float] = []
        rows: list[list[float]] = []
        jds: list[float] = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A_l, self._B_l, strict=True):
            # joints lie in z = 0 of their frames (B_z = A_z = 0)
            bx = r00 * bx0 + r01 * by0
            by = r10 * bx0 + r11 * by0
            bz = r20 * bx0 + r21 * by0
            lx, ly, lz = px + bx - ax, py + by - ay, pz + bz
            q = math.sqrt(lx * lx + ly * ly + lz * lz)
            iq = 1.0 / q
            sx, sy, sz = lx * iq, ly * iq, lz * iq
            qs.append(q)
            rows.append([sx, sy, sz, by * sz - bz * sy, bz * sx - bx * sz, bx * sy - by * sx])
            if twist is not None:
                wbx, wby, wbz = wy * bz - wz * by, wz * bx - wx * bz, wx * by - wy * bx
                ux, uy, uz = vx + wbx, vy + wby, vz + wbz
                qd = sx * ux + sy * uy + sz * uz
                jds.append(
                    (ux * ux + uy * uy + uz * uz - qd * qd) * iq
                    + sx * (wy * wbz - wz * wby)
                    + sy * (wz * wbx - wx * wbz)
                    + sz * (wx * wby - wy * wbx)
                )
        return qs, rows, jds

    def ik(self, X: np.ndarray) -> np.ndarray:
        """Leg lengths q_i = ‖P + R·B_i − A_i‖ (m), (6,)."""
        R = rotation(X[3], X[4], X[5])
        L = self.B @ R.T + (X[:3] - self.A)
        return np.sqrt((L * L).sum(axis=1))

    def leg_vectors(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S (6,3) unit leg vectors from A_i to B_i, q (6,))."""
        _, _, S, q = self._legs(X)
        return S, q

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """J (6,6) with q̇ = J·[v; ω]; row i = [S_iᵀ, ((R B_i) × S_i)ᵀ]."""
        return np.array(self._kin(X, None)[1])

    def _jacobian_parts(
        self, X: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(R, b, S, q, J) at pose X."""
        R, b, S, q = self._legs(X)
        J = np.empty((6, 6))
        J[:, :3] = S
        J[:, 3:] = cross_rows(b, S)
        return R, b, S, q, J

    def twist_from_joint_rates(self, X: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """ẋ = J⁻¹ q̇ at pose X (e.g. after :meth:`fk` of a measured sample)."""
        lu, piv, info = _dgetrf(np.array(self._kin(X, None)[1]))
        if info != 0:
            raise SingularPoseError(f"twist_from_joint_rates: J is singular at pose {X}")
        return _dgetrs(lu, piv, np.asarray(qdot, dtype=float))[0]

    def jacobian_dot(self, X: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """J̇ (6,6) along the twist: row i = [Ṡ_iᵀ, ((ω×b_i)×S_i + b_i×Ṡ_i)ᵀ]."""
        _, b, S, q, J = self._jacobian_parts(X)
        w = twist[3:]
        qd = J @ twist
        wb = cross_rows(np.broadcast_to(w, b.shape), b)  # ω × b_i
        u = twist[:3] + wb  # velocity of platform joint i
        Sd = (u - qd[:, None] * S) / q[:, None]
        Jd = np.empty((6, 6))
        Jd[:, :3] = Sd
        Jd[:, 3:] = cross_rows(wb, S) + cross_rows(b, Sd)
        return Jd

    def jdot_xdot(self, X: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """J̇·ẋ (6,) without forming J̇: (‖u_i‖² − q̇_i²)/q_i + S_i·(ω×(ω×b_i))."""
        _, b, S, q, J = self._jacobian_parts(X)
        return self._jdot_xdot(b, S, q, J, twist)

    @staticmethod
    def _jdot_xdot(
        b: np.ndarray, S: np.ndarray, q: np.ndarray, J: np.ndarray, twist: np.ndarray
    ) -> np.ndarray:
        w = twist[3:]
        wb = cross_rows(np.broadcast_to(w, b.shape), b)
        u = twist[:3] + wb
        qd = J @ twist
        wwb = cross_rows(np.broadcast_to(w, b.shape), wb)
        return ((u * u).sum(axis=1) - qd * qd) / q + (S * wwb).sum(axis=1)

    @staticmethod
    def euler_rate_matrix(X: np.ndarray) -> np.ndarray:
        """E(η) (3,3) with ω = E·[φ̇, θ̇, ψ̇] for R = Rz(ψ)Ry(θ)Rx(φ)."""
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        return np.array(((cp * ct, -sp, 0.0), (sp * ct, cp, 0.0), (-st, 0.0, 1.0)))

    @staticmethod
    def euler_rate_matrix_dot(X: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
        """Ė (3,3): time derivative of E(η) along η̇."""
        ct, st = math.cos(X[4]), math.sin(X[4])
        cp, sp = math.cos(X[5]), math.sin(X[5])
        td, pd = eta_dot[1], eta_dot[2]
        return np.array(
            (
                (-sp * pd * ct - cp * st * td, -cp * pd, 0.0),
                (cp * pd * ct - sp * st * td, -sp * pd, 0.0),
                (-ct * td, 0.0, 0.0),
            )
        )

    def pose_rates_to_twist(self, X: np.ndarray, Xdot: np.ndarray) -> np.ndarray:
        """[Ṗ; E(η) η̇]."""
        out = np.empty(6)
        out[:3] = Xdot[:3]
        out[3:] = self.euler_rate_matrix(X) @ Xdot[3:]
        return out

    def pose_acc_to_twist_dot(
        self, X: np.ndarray, Xdot: np.ndarray, Xddot: np.ndarray
    ) -> np.ndarray:
        """[P̈; E η̈ + Ė η̇]."""
        out = np.empty(6)
        out[:3] = Xddot[:3]
        out[3:] = (
            self.euler_rate_matrix(X) @ Xddot[3:]
            + self.euler_rate_matrix_dot(X, Xdot[3:]) @ Xdot[3:]
        )
        return out

    def fk_series(self, q: np.ndarray, X0: np.ndarray) -> np.ndarray:
        """Forward kinematics of a joint series (N, 6), each sample warm-started from the
        previous pose as on the hardware; ``X0`` seeds the first (e.g. the desired pose)."""
        out = np.empty((q.shape[0], 6))
        X = np.asarray(X0, dtype=float).copy()
        for k in range(q.shape[0]):
            X = self.fk(q[k], X)
            out[k] = X
        return out

    def fk(
        self,
        q: np.ndarray,
        X0: np.ndarray,
        iterations: int = 12,
        tol: float = 1e-11,
    ) -> np.ndarray:
        """Forward kinematics by Newton–Raphson on q(X) − q, warm-started from ``X0``.

        Each iteration solves (J·blkdiag(I, E)) ΔX = q − q(X), reusing the first
        iterate's LU factorisation while the residual falls by more than 1000× per step
        (simplified Newton) and refactoring otherwise. Stops when max|q(X) − q| < ``tol``
        (m); from the previous servo sample that takes 2 iterations.

        Raises:
            SingularPoseError: cond(J) exceeds ``params.cond_limit`` at an iterate, or
                no convergence within ``iterations``.
        """
        X = np.array(X0, dtype=float)
        qm = [float(v) for v in q]
        err = prev_err = math.inf
        lu = piv = None
        for it in range(iterations + 1):
            if lu is None:
                qx, rows, _ = self._kin(X, None)
            else:
                qx = self._ik_list(X)
            r = [a - b for a, b in zip(qm, qx, strict=True)]
            err = max(abs(v) for v in r)
            if err < tol:
                return X
            if it == iterations:
                break
            if lu is not None and err > 1e-3 * prev_err:
                # far from the solution (cold start): refresh the Jacobian, full Newton
                qx, rows, _ = self._kin(X, None)
                lu = None
            if lu is None:
                lu, piv = self._fk_factor(X, rows)
            prev_err = err
            # Simplified Newton: the first iterate's factorisation is reused; from a warm
            # start the steps are so small that convergence stays practically quadratic.
            dx, _ = _dgetrs(lu, piv, np.array(r))
            X += dx
        raise SingularPoseError(
            f"fk: no convergence in {iterations} iterations (residual {err:.3g} m > "
            f"tol {tol:g} m) from X0 = {np.array2string(np.asarray(X0), precision=5)}"
        )

    def _fk_factor(self, X: np.ndarray, rows: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
        """LU of ∂q/∂X = J·blkdiag(I, E(η)), with the singularity guard."""
        E = self.euler_rate_matrix(X).tolist()
        jx = [
            [
                *row[:3],
                row[3] * E[0][0] + row[4] * E[1][0] + row[5] * E[2][0],
                row[3] * E[0][1] + row[4] * E[1][1] + row[5] * E[2][1],
                row[5] + row[3] * E[0][2] + row[4] * E[1][2],
            ]
            for row in rows
        ]
        lu, piv, info = _dgetrf(np.array(jx))
        anorm = max(sum(abs(row[j]) for row in jx) for j in range(6))
        rcond = _dgecon(lu, anorm, norm="1")[0] if info == 0 else 0.0
        # The guard uses LAPACK's 1-norm estimate of cond(J·blkdiag(I, E)): an SVD would
        # cost more than the whole Newton step; at the workspace's small angles E ≈ I and
        # cond₁ is within a factor 6 of the 2-norm cond(J).
        if rcond * self.cond_limit < 1.0:
            c = math.inf if rcond == 0.0 else 1.0 / rcond
            raise SingularPoseError(
                f"fk: cond(J) ≈ {c:.3g} exceeds the limit {self.cond_limit:g} "
                f"at pose {np.array2string(X, precision=5)}"
            )
        return lu, piv

    def _ik_list(self, X: np.ndarray) -> list[float]:
        """Leg lengths as plain floats (the FK residual)."""
        R = rotation(X[3], X[4], X[5]).tolist()
        (r00, r01, _), (r10, r11, _), (r20, r21, _) = R
        px, py, pz = float(X[0]), float(X[1]), float(X[2])
        out = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A_l, self._B_l, strict=True):
            lx = px + r00 * bx0 + r01 * by0 - ax
            ly = py + r10 * bx0 + r11 * by0 - ay
            lz = pz + r20 * bx0 + r21 * by0
            out.append(math.sqrt(lx * lx + ly * ly + lz * lz))
        return out

    def condition_number(self, X: np.ndarray) -> float:
        """cond(J(X)) (2-norm)."""
        s = np.linalg.svd(self.jacobian(X), compute_uv=False)
        return float(s[0] / s[-1]) if s[-1] > 0 else math.inf

    # -- dynamics ------------------------------------------------------------------------
    def platform_terms(
        self, X: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M_p, C_p ẋ, G_p) of platform + payloads via Pinocchio, base-frame twist coords.

        Pinocchio's free-flyer velocity is the body-frame twist ν = Tᵀẋ with
        T = blkdiag(R, R). Then F_p = T τ, so M_p = T M_ff Tᵀ and, since
        ν̇ = Tᵀẍ + Ṫᵀẋ with Ṫᵀẋ = [−Rᵀ(ω × v); 0], C_pẋ = T(M_ff Ṫᵀẋ + nle − g),
        G_p = T g.
        """
        R = rotation(X[3], X[4], X[5])
        return self._pin_terms(R, X, twist)

    def _pin_terms(
        self, R: np.ndarray, X: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        model, data = self._pin_model, self._pin_data
        qpin = self._pin_q
        qpin[:3] = X[:3]
        qpin[3:] = pin.Quaternion(R).coeffs()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.reshape(-1).tolist()
        vx, vy, vz, wx, wy, wz = twist.tolist()
        cx, cy, cz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx  # ω × v
        # body-frame twist ν = Tᵀẋ and the correction acceleration Ṫᵀẋ = [−Rᵀ(ω × v); 0]
        nu_a = np.array(
            (
                r00 * vx + r10 * vy + r20 * vz,
                r01 * vx + r11 * vy + r21 * vz,
                r02 * vx + r12 * vy + r22 * vz,
                r00 * wx + r10 * wy + r20 * wz,
                r01 * wx + r11 * wy + r21 * wz,
                r02 * wx + r12 * wy + r22 * wz,
                -(r00 * cx + r10 * cy + r20 * cz),
                -(r01 * cx + r11 * cy + r21 * cz),
                -(r02 * cx + r12 * cy + r22 * cz),
                0.0,
                0.0,
                0.0,
            )
        )
        # rnea with the correction acceleration gives M_ff Ṫᵀẋ + C ν + g in one pass.
        tx, ty, tz, nx, ny, nz = pin.rnea(model, data, qpin, nu_a[:6], nu_a[6:]).tolist()
        # M_p is the body's spatial inertia moved to world-aligned axes at P, which is
        # T M_ff Tᵀ for a single free-flyer (cheaper than crba + two 6x6 products).
        Mp = pin.SE3(R, self._zero3).act(model.inertias[1]).matrix()
        # gravity's generalized force: the inertia times the upward acceleration g e_z
        Gp = self.g * Mp[:, 2]
        CG = np.array(
            (
                r00 * tx + r01 * ty + r02 * tz,
                r10 * tx + r11 * ty + r12 * tz,
                r20 * tx + r21 * ty + r22 * tz,
                r00 * nx + r01 * ny + r02 * nz,
                r10 * nx + r11 * ny + r12 * nz,
                r20 * nx + r21 * ny + r22 * nz,
            )
        )
        return Mp, CG - Gp, Gp

    def platform_terms_crba(
        self, X: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Same as :meth:`platform_terms` through crba / rnea / generalized gravity.

        Kept as an independent Pinocchio path for tests: M_p = T M_ff Tᵀ,
        C_pẋ = T(rnea(q, ν, Ṫᵀẋ) − g), G_p = T g with T = blkdiag(R, R).
        """
        model, data = self._pin_model, self._pin_data
        R = rotation(X[3], X[4], X[5])
        qpin = np.concatenate((X[:3], pin.Quaternion(R).coeffs()))
        Rt = R.T
        v, w = twist[:3], twist[3:]
        nu = np.concatenate((Rt @ v, Rt @ w))
        a = np.zeros(6)
        a[:3] = -(Rt @ _cross3(w, v))
        tau = pin.rnea(model, data, qpin, nu, a)
        grav = pin.computeGeneralizedGravity(model, data, qpin)
        Mff = pin.crba(model, data, qpin)
        Mff = np.triu(Mff) + np.triu(Mff, 1).T
        T = np.zeros((6, 6))
        T[:3, :3] = R
        T[3:, 3:] = R
        return T @ Mff @ T.T, T @ (tau - grav), T @ grav

    def platform_terms_closed_form(
        self, X: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M_p, C_p ẋ, G_p) from the closed form (docs/design.md §2.1) for the composite body.

        M_p = [[m I, −m D], [m D, R I_c Rᵀ − m D D]], D = skew(R d);
        C_pẋ = [m ω×(ω×r); ω×(I_w ω) + m r×(ω×(ω×r))]; G_p = [m V_g; m r × V_g].
        """
        R = rotation(X[3], X[4], X[5])
        return self._closed_form(R, twist[3:], self.body)

    def _closed_form(
        self, R: np.ndarray, w: np.ndarray, body: Body
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if body is self.body:
            d, Ic = self._body_com_l, self._body_inertia_l
        else:
            d, Ic = body.com.tolist(), body.inertia.tolist()
        Mp, r, Iw = rigid_body_inertia(R.reshape(-1).tolist(), body.mass, d, Ic)
        mg = body.mass * self.g
        Gp = [0.0, 0.0, mg, r[1] * mg, -r[0] * mg, 0.0]
        CG = rigid_body_bias(body.mass, self.g, r, Iw, w.tolist())
        return Mp, np.array([a - b for a, b in zip(CG, Gp, strict=True)]), np.array(Gp)

    def _platform(
        self, X: np.ndarray, twist: np.ndarray, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.backend == "pinocchio":
            return self._pin_terms(R, X, twist)
        return self._closed_form(R, twist[3:], self.body)

    def joint_dynamics(
        self, X: np.ndarray, twist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint-space model (corrected), motor torque units (N·m).

        M = k_f J⁻ᵀ M_p J⁻¹ + k_α I_m I₆, C q̇ = k_f J⁻ᵀ (C_p ẋ − M_p J⁻¹ J̇ ẋ),
        G = k_f J⁻ᵀ G_p, evaluated at pose X with twist ẋ (so q̇ = J ẋ).

        Returns:
            (M (6,6), C q̇ (6,), G (6,)).
        """
        R = rotation(X[3], X[4], X[5])
        _, rows, jds = self._kin(X, twist, R)
        J = np.array(rows)
        Mp, Cp, Gp = self._platform(X, twist, R)
        lu, piv, info = _dgetrf(J)
        if info != 0:
            raise SingularPoseError(f"joint_dynamics: J is singular at pose {X}")
        Ji, _ = _dgetri(lu, piv)
        JiT = Ji.T
        # k_f J⁻ᵀ M_p, shared by M, C q̇ and G
        K = JiT @ (self.k_f * Mp)
        M = K @ Ji
        M += self._rotor_I
        Cqd = self.k_f * (JiT @ Cp) - K @ (Ji @ np.array(jds))
        G = self.g * K[:, 2] if self._gravity_from_mass else self.k_f * (JiT @ Gp)
        return M, Cqd, G

    def inverse_dynamics(
        self, X: np.ndarray, twist: np.ndarray, twist_dot: np.ndarray
    ) -> np.ndarray:
        """Γ = M q̈ + C q̇ + G + Γ_f(q̇) for a pose trajectory sample (N·m, (6,))."""
        J = self.jacobian(X)
        qd = J @ twist
        qdd = J @ twist_dot + self.jdot_xdot(X, twist)
        M, Cqd, G = self.joint_dynamics(X, twist)
        return M @ qdd + Cqd + G + self.friction(qd)

    def friction(self, qdot: np.ndarray) -> np.ndarray:
        """Nominal friction torque Γ_f = k_f (f_v q̇ + f_s tanh(q̇ / v_ε)) (N·m).

        v_ε = params.friction_smoothing_velocity replaces sign() so that feedforward
        torques stay continuous through velocity reversals.
        """
        return self._fv * qdot + self._fs * np.tanh(qdot / self._veps)

    def kinetic_energy(self, X: np.ndarray, twist: np.ndarray) -> float:
        """½ ẋᵀ M_p ẋ + ½ (k_α I_m / k_f) ‖q̇‖²: energy in leg-force units (J)."""
        Mp, _, _ = self.platform_terms_closed_form(X, twist)
        qd = self.jacobian(X) @ twist
        return 0.5 * float(twist @ Mp @ twist) + 0.5 * self.rotor / self.k_f * float(qd @ qd)

    def potential_energy(self, X: np.ndarray) -> float:
        """m g z_com (J) of platform + payloads."""
        R = rotation(X[3], X[4], X[5])
        return self.body.mass * self.g * float(X[2] + R[2] @ self.body.com)
