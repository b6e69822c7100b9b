"""Hexapod parameters: rigid bodies, the true-plant settings, the preset dataclass and the
TOML preset loading with its validation (docs/design.md §2.1).

The MISTRAL and FOEHN presets live in ``hil/presets/<name>.toml``; every field is checked
against its kind and range when loaded (:class:`PresetError` names the bad one).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.presets import PRESET_DIR

logger = logging.getLogger(__name__)

PRESET_NAMES = ("mistral", "foehn")
CALIBRATED_SUFFIX = "_calibrated"  # hil/presets/<robot>_calibrated.toml written by hil calibrate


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
    # mechanics beyond the rigid legs (docs/design.md §2.1), off at 0
    leg_inertia: float = 0.0  # kg·m², each leg's swing inertia about its base joint
    joint_friction: float = 0.0  # N·m, Coulomb friction of a leg's passive joints
    joint_viscous_friction: float = 0.0  # N·m·s/rad, their viscous friction
    joint_regularisation_velocity: float = 1.0e-3  # rad/s, tanh of the joint friction
    # the drive-side stage (drive_emulator.plants.drive_side, docs/design.md §2.4), off at 0
    current_loop_bandwidth: float = 0.0  # Hz
    torque_ripple: float = 0.0  # relative amplitude
    ripple_periods: int = 6  # per motor revolution
    cogging_torque: float = 0.0  # N·m
    cogging_periods: int = 36  # per motor revolution
    encoder_bits: int = 0  # sensor bits per motor revolution
    transport_delay: float = 0.0  # extra fieldbus cycles (fractional allowed)
    axial_stiffness: float = 0.0  # N/m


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
# "frac" ([0, 1]), "vec3pos", "vec3", "int_pos", "int_nonneg", "bool", "str", "angle" (0 < a < 60).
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
        "leg_inertia": "nonneg",
        "joint_friction": "nonneg",
        "joint_viscous_friction": "nonneg",
        "joint_regularisation_velocity": "pos",
        "current_loop_bandwidth": "nonneg",
        "torque_ripple": "frac",
        "ripple_periods": "int_pos",
        "cogging_torque": "nonneg",
        "cogging_periods": "int_pos",
        "encoder_bits": "int_nonneg",
        "transport_delay": "nonneg",
        "axial_stiffness": "nonneg",
    },
}
# Fields a preset may leave out: they take the TruePlantDefaults default (effect off), so
# presets written before the effect existed still load and behave as they did.
_OPTIONAL: dict[str, frozenset[str]] = {
    "plant": frozenset(
        f
        for f, d in TruePlantDefaults.__dataclass_fields__.items()
        if d.default is not dataclasses.MISSING
    )
}

_KIND_TEXT = {
    "pos": "a finite number > 0",
    "nonneg": "a finite number >= 0",
    "frac": "a number in [0, 1]",
    "vec3pos": "a list of 3 numbers > 0",
    "vec3": "a list of 3 finite numbers",
    "int_pos": "an integer >= 1",
    "int_nonneg": "an integer >= 0",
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
    if kind in ("int_pos", "int_nonneg"):
        low = 1 if kind == "int_pos" else 0
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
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
                if key in _OPTIONAL.get(section, ()):
                    continue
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
        # a calibrated variant (hil calibrate) is selectable by name like its base robot
        if name not in PRESET_NAMES and name.removesuffix(CALIBRATED_SUFFIX) not in PRESET_NAMES:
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
