"""The true hexapod plant: pose integration with the effects the controllers do not know.

docs/design.md §2.1 "For simulation integrate the pose": the state is the platform pose (P, R) and
the base-frame twist ẋ = [v; ω]; each servo period is split into ``substeps`` steps of a
linearly implicit (semi-implicit Euler) scheme

    (M_p + Jᵀ diag(m_r + h c_i) J) ẋ⁺ = M_p ẋ + Jᵀ (m_r q̇ + h (F − m_r J̇ẋ − F_d − F_b))
                                          − h (C_p ẋ + G_p)

with m_r = k_α I_m / k_f (the rotor inertia reflected to the leg, kg), F = Γ / k_f the
motor force (N), q̇ = J ẋ, and the friction written as F_f = c(q̇)·q̇ with its *chord*
c(q̇) = f_v + F_level(q̇)·tanh(q̇/v_r)/q̇ taken at the start of the substep and applied to
the new velocity (solved in increment form, A·Δẋ = Jᵀ h(F − m_r J̇ẋ − F_d − F_b − c q̇)
− h(C_pẋ + G_p), where the rotor term cancels). The chord is positive and bounded
(F_level/v_r at rest), so the step stays stable however stiff the stiction regime is
and does not chatter (for a single leg it cannot overshoot through zero velocity):
stiction holds with a creep of the order of ``regularisation_velocity`` times
atanh(load / stiction). The pose then moves with the new twist (P += h v,
R ← exp(h ω̂) R). The encoder reads q = IK(X) exactly; there is no FK in the plant.

True-plant effects (each configurable through :class:`TruePlantDefaults`, defaults on,
numbers and reasons in ``hil/presets/<name>.toml``), all seeded by :meth:`reset`:

* payload bodies (mass, centre-of-mass offset, inertia), changeable mid-run with
  :meth:`HexapodPlant.set_payloads`;
* leg masses: a fraction ``leg_mass_platform_fraction`` of each leg's mass is lumped as
  a point mass at its platform joint and moves with the platform; the rest sits at the
  base joint and does not move (a simple model that keeps the rigid-body structure);
* friction beyond the nominal model: per-leg f_v and f_s drawn within ±``friction_error``
  from the seed, and a Stribeck peak ``stiction_ratio``·F_c decaying with
  ``stribeck_velocity``, regularised by tanh(q̇ / ``regularisation_velocity``);
* a screw-misalignment force ``screw_disturbance``·sin(k_α q_i + φ_i) on each leg
  (periodic at the screw rotation frequency; phases φ_i from the seed);
* measurement noise on q and q̇ (``noise_q``, ``noise_qdot``), drawn once per step so
  that repeated :meth:`measure` calls within a period agree; :meth:`truth` is noise-free.
* each leg's swing about its base joint: inertia ``leg_inertia`` and the passive joints'
  friction (``joint_friction``, ``joint_viscous_friction``), both on the swing rate
  ω_l = S × u_B / q, integrated implicitly in the same step (``leg_swing`` of
  ``hil.core.robots.hexapod.kinematics``, called here and compiled in the kernel);
* the drive-side stage (current loop, ripple, cogging, transport delay, encoder
  resolution, compliance; ``drive_emulator.plants.drive_side``, docs/design.md §2.4),
  shared by both backends: it shapes the torque before the backend steps and the
  measured q after.

The holding brake: while ``brake[i]`` is true leg i is clamped by a stiff spring-damper
(``brake_stiffness``, ``brake_damping``) anchored at the leg length where the brake
engaged; it is integrated implicitly in the same step (the spring adds k·h to the
chord), so it is stable at any stiffness (deflection = leg force / stiffness, e.g.
49 µm at 18 N·m with the presets). With torque off and no brake, gravity pulls the
platform down through the legs' friction until the legs reach their mechanical end
stops (``leg_min`` / ``leg_max``, one-sided spring-dampers integrated the same way).

Cost (``reuse_mass_matrix`` on, 4 substeps): M_p is evaluated once per period (its
effect on the motion measured at 1.5 nm); ``reuse_kinematics`` also keeps J and J̇ẋ of
the first substep (2.4 µm on a 31 mm motion, a small saving). Figures and the test that
measures them: tests/component/test_hexapod_plant.py.

Backends (``backend``): ``"python"`` is the reference written above, operation by
operation; ``"compiled"`` runs the same period as one numba kernel on preallocated
arrays (``drive_emulator.plants.hexapod_kernel``), agreeing with the reference to
rounding (measured in tests/component/test_hexapod_kernel.py) at a few µs per period.
Both draw the measurement noise from the same seeded stream, once per period.

The torque and position registers' quantization and the velocity estimate belong to the
drive.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.linalg import lapack

from drive_emulator.plants.base import JointSample, Plant, PlantTruth
from drive_emulator.plants.drive_side import DriveSide, DriveSideEffects
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.kinematics import (
    leg_rates,
    leg_state,
    leg_swing,
    leg_swing_rate2,
    swing_matrix,
)
from hil.core.robots.hexapod.params import Body, HexapodParams, TruePlantDefaults, composite_body
from hil.core.robots.hexapod.spatial import (
    rigid_body_bias,
    rigid_body_inertia,
    rotation,
)

logger = logging.getLogger(__name__)
_Z_BLOCK = 256  # periods of noise draws taken from the seeded stream at once (compiled)

BACKENDS = ("python", "compiled")

_dposv = lapack.dposv


def effects_off(defaults: TruePlantDefaults) -> TruePlantDefaults:
    """The same integrator settings with every true-plant effect switched off.

    The plant then follows the nominal model exactly except for the tanh
    regularisation of the friction sign (``regularisation_velocity``).
    """
    return replace(
        defaults,
        leg_mass=0.0,
        friction_error=0.0,
        stribeck=False,
        screw_disturbance=0.0,
        noise_q=0.0,
        noise_qdot=0.0,
        leg_inertia=0.0,
        joint_friction=0.0,
        joint_viscous_friction=0.0,
        current_loop_bandwidth=0.0,
        torque_ripple=0.0,
        cogging_torque=0.0,
        encoder_bits=0,
        transport_delay=0.0,
        axial_stiffness=0.0,
    )


class HexapodPlant(Plant):
    """Gough-Stewart hexapod true plant (6 axes, joint q = leg length in m).

    Args:
        params: hexapod preset.
        payloads: payload bodies fixed to the platform at reset.
        effects: true-plant effect settings; default ``params.plant``.
        initial_pose: pose at reset; default the home pose.
        substeps: overrides ``effects.substeps`` (≥ 1; docs/design.md §2.1 asks for ≥ 4).
        backend: ``"python"`` (the reference) or ``"compiled"`` (the numba kernel, compiled
            or loaded from its disk cache here, before the first step).

    ``step`` is real-time safe in the sense of doing no I/O; the Python backend allocates
    small temporaries, the compiled one works on arrays allocated here.
    """

    n_axes = 6

    def __init__(
        self,
        params: HexapodParams,
        payloads: Sequence[Body] = (),
        effects: TruePlantDefaults | None = None,
        initial_pose: np.ndarray | None = None,
        substeps: int | None = None,
        backend: str = "python",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
        self.params = params
        self.effects = params.plant if effects is None else effects
        self.substeps = int(self.effects.substeps if substeps is None else substeps)
        if self.substeps < 1:
            raise ValueError(f"substeps={self.substeps}: must be an integer >= 1")
        self.backend = backend
        self._kernel: Any = None
        if backend == "compiled":
            from drive_emulator.plants import hexapod_kernel

            self._kernel = hexapod_kernel
            self._kst = np.zeros(hexapod_kernel.S_SIZE)
            self._kc = np.zeros(hexapod_kernel.C_SIZE)
            self._kwk = np.zeros(hexapod_kernel.W_SIZE)
            self._ktorques = np.zeros(6)
            k, st = hexapod_kernel, self._kst
            # views: the kernel writes them in place each period; readers copy
            self._q_true = st[k.S_Q : k.S_Q + 6]
            self._qd_true = st[k.S_QD : k.S_QD + 6]
            noisy = self.effects.noise_q > 0.0 or self.effects.noise_qdot > 0.0
            self._q_meas = st[k.S_QM : k.S_QM + 6] if noisy else self._q_true
            self._qd_meas = st[k.S_QDM : k.S_QDM + 6] if noisy else self._qd_true
            # the noise draws, 12 per period, taken from the seeded stream in blocks (the
            # same numbers in the same order as 12 at a time; reset() empties the block)
            self._zb = np.zeros((_Z_BLOCK, 12))
            self._zi = _Z_BLOCK
            self._kbrk_set = True
        self.model = HexapodModel(params)  # geometry + nominal helpers (not in the hot path)
        self.k_alpha = np.full(6, params.k_alpha)
        # the drive-side stage, shared by both backends (docs/design.md §2.4)
        self.drive_side = DriveSide(
            DriveSideEffects.of(self.effects), self.k_alpha, np.full(6, 1.0 / params.k_f)
        )
        if self._kernel is not None:
            # what the compiled step reads or writes every period, looked up once: the
            # brake request, the pose/twist/work block it reads back in one go, the drive
            # side's arrays (filled in place, never replaced) and the fixed flags
            k = self._kernel
            self._kbrk = self._kst[k.S_BRK : k.S_BRK + 6]
            self._khead = self._kst[k.S_P : k.S_WORK + 2]
            self._kds = self.drive_side.arrays
            self._kstage = k.F_STAGE if self.drive_side.torque_side else 0
            self._knoisy = noisy
        self.rated_torque = np.full(6, params.rated_torque)
        self.max_torque = np.full(6, params.max_torque)
        # the joint-space mass matrix's diagonal at home without payload, torque units
        # (MISTRAL: 0.347 N·m per m/s²); a payload makes the drives' loops slower, not unstable
        home_m, _, _ = self.model.joint_dynamics(self.model.home_pose(), np.zeros(6))
        self.axis_inertia = np.diag(home_m).copy()
        self.max_speed_rpm = np.full(6, params.max_speed_rpm)
        self._A = [tuple(float(v) for v in a) for a in params.base_joints]
        self._B = [tuple(float(v) for v in b) for b in params.platform_joints]
        self._leg_consts: list[tuple[float, ...]] = []
        self._kf = params.k_f
        self._mr = params.k_alpha * params.motor_inertia / params.k_f  # kg, per leg
        self._g = params.gravity
        self._initial_pose = (
            self.model.home_pose() if initial_pose is None else np.array(initial_pose, float)
        )
        if self._initial_pose.shape != (6,):
            raise ValueError(f"initial_pose has shape {self._initial_pose.shape}, expected (6,)")
        self._payloads: tuple[Body, ...] = tuple(payloads)
        # External leg forces (N, joint side, + extends the leg): scenario load steps.
        self.external_force = np.zeros(6)
        self.track_energy = False
        self.work_motor = 0.0  # J, ∫ F·q̇ dt of the motor (+ external) leg forces
        self.work_friction = 0.0  # J, work of friction, disturbance and brake forces
        self._buf = np.empty(84)  # J rows | [w_i J_i, f_i] rows | C_pẋ + G_p
        self._set_body()
        self.reset(0)
        if self._kernel is not None:
            self.warm_up()

    # -- configuration -------------------------------------------------------------------
    def _set_body(self) -> None:
        e = self.effects
        bodies = [self.params.platform_body, *self._payloads]
        lump = e.leg_mass * e.leg_mass_platform_fraction
        if lump > 0.0:
            bodies += [Body.point(lump, b) for b in self.params.platform_joints]
        self.body = composite_body(bodies)
        self._m = self.body.mass
        self._d = tuple(float(v) for v in self.body.com)
        self._Ic_l = self.body.inertia.tolist()
        if self._kernel is not None:
            self._load_constants()

    def set_payloads(self, bodies: Sequence[Body]) -> None:
        """Replace the payload bodies now (mid-run allowed; the state is kept)."""
        self._payloads = tuple(bodies)
        self._set_body()
        logger.debug("payloads set: total moving mass %.3f kg", self._m)

    @property
    def payloads(self) -> tuple[Body, ...]:
        """The payload bodies currently fixed to the platform."""
        return self._payloads

    def true_model(self) -> HexapodModel:
        """A :class:`HexapodModel` of the true rigid body (payloads and leg lumps)."""
        e = self.effects
        lump = e.leg_mass * e.leg_mass_platform_fraction
        extra = [Body.point(lump, b) for b in self.params.platform_joints] if lump > 0 else []
        return HexapodModel(self.params, [*self._payloads, *extra], backend="closed_form")

    # -- state ---------------------------------------------------------------------------
    def reset(self, seed: int) -> None:
        """Initial pose at rest; friction errors, disturbance phases, noise re-seeded."""
        e = self.effects
        p = self.params
        rng = np.random.default_rng(seed)
        # Draw every random quantity whatever the switches, so that switching one effect
        # off does not change the others for the same seed.
        u_fv = rng.uniform(-1.0, 1.0, 6)
        u_fs = rng.uniform(-1.0, 1.0, 6)
        phases = rng.uniform(0.0, 2.0 * math.pi, 6)
        self._rng = np.random.default_rng(rng.integers(0, 2**63))
        self._zi = _Z_BLOCK  # compiled backend: the draws block is of the old stream
        self.fv = p.viscous_friction * (1.0 + e.friction_error * u_fv)
        self.fc = p.dry_friction * (1.0 + e.friction_error * u_fs)
        self.fst = self.fc * (e.stiction_ratio if e.stribeck else 1.0)
        self.phases = phases
        self.drive_side.reset(seed)
        # per-leg constants of the hot loop: A_x, A_y, B_x, B_y, f_v, F_c, F_st, φ
        self._leg_consts = [
            (a[0], a[1], b[0], b[1], fv_i, fc_i, fst_i, ph_i)
            for a, b, fv_i, fc_i, fst_i, ph_i in zip(
                self._A,
                self._B,
                self.fv.tolist(),
                self.fc.tolist(),
                self.fst.tolist(),
                phases.tolist(),
                strict=True,
            )
        ]
        if self._kernel is not None:
            self._load_constants()
        self._t = 0.0
        self.external_force[:] = 0.0
        self._brake_on = [False] * 6
        self._qlock = [0.0] * 6
        self.work_motor = 0.0
        self.work_friction = 0.0
        self.set_state(self._initial_pose, np.zeros(6))

    def set_state(self, pose: np.ndarray, twist: np.ndarray) -> None:
        """Put the platform at ``pose`` with base-frame ``twist`` (for tests, scenarios)."""
        pose = np.asarray(pose, dtype=float)
        self._P = [float(pose[0]), float(pose[1]), float(pose[2])]
        self._R = rotation(pose[3], pose[4], pose[5]).reshape(-1).tolist()
        self._tw = [float(v) for v in twist]
        if self._kernel is not None:
            k, st = self._kernel, self._kst
            st[k.S_P : k.S_P + 3] = self._P
            st[k.S_R : k.S_R + 9] = self._R
            st[k.S_TW : k.S_TW + 6] = self._tw
            st[k.S_WORK : k.S_WORK + 2] = (self.work_motor, self.work_friction)
            st[k.S_QLOCK : k.S_QLOCK + 6] = self._qlock
            st[k.S_BRON : k.S_BRON + 6] = self._brake_on
            k.joints(st, self._kc)
        self._update_measurement()

    @property
    def time(self) -> float:
        """Emulated time in seconds since reset."""
        return self._t

    def pose(self) -> np.ndarray:
        """True pose [x y z φ θ ψ] (``euler_from_rotation`` on the row-major R)."""
        R = self._R
        theta = -math.asin(max(-1.0, min(1.0, R[6])))
        return np.array([*self._P, math.atan2(R[7], R[8]), theta, math.atan2(R[3], R[0])])

    def twist(self) -> np.ndarray:
        """True base-frame twist [v; ω]."""
        return np.array(self._tw)

    # -- kinematics in plain floats (numpy call overhead dominates at this size) ----------
    def _legs(self) -> tuple[list[list[float]], list[float], list[float], list[float]]:
        """(J rows, q, q̇, J̇ẋ) at the current state."""
        r00, r01, _, r10, r11, _, r20, r21, _ = self._R
        px, py, pz = self._P
        vx, vy, vz, wx, wy, wz = self._tw
        rows: list[list[float]] = []
        qs: list[float] = []
        qds: list[float] = []
        jds: list[float] = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A, self._B, strict=True):
            bx, by, bz, _, _, _, q, iq, sx, sy, sz, cx, cy, cz = leg_state(
                r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0
            )
            qd, jd = leg_rates(bx, by, bz, iq, sx, sy, sz, vx, vy, vz, wx, wy, wz)
            rows.append([sx, sy, sz, cx, cy, cz])
            qs.append(q)
            qds.append(qd)
            jds.append(jd)
        return rows, qs, qds, jds

    def _joints(self) -> tuple[list[float], list[float]]:
        """(q, q̇) at the current state: the encoder side of :meth:`_legs`."""
        r00, r01, _, r10, r11, _, r20, r21, _ = self._R
        px, py, pz = self._P
        vx, vy, vz, wx, wy, wz = self._tw
        qs: list[float] = []
        qds: list[float] = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A, self._B, strict=True):
            bx, by, bz, lx, ly, lz, q, *_ = leg_state(
                r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0
            )
            # q̇ = l·u / q: leg_rates' S·u rounded otherwise; the encoder keeps its bits
            qs.append(q)
            qds.append(
                (
                    lx * (vx + wy * bz - wz * by)
                    + ly * (vy + wz * bx - wx * bz)
                    + lz * (vz + wx * by - wy * bx)
                )
                / q
            )
        return qs, qds

    def _platform(self) -> tuple[np.ndarray, list[float], list[list[float]]]:
        """(M_p, r = R d, I_w = R I_c Rᵀ) of the composite body at the current R."""
        return rigid_body_inertia(self._R, self._m, self._d, self._Ic_l)

    def _bias(self, r: list[float], Iw: list[list[float]]) -> list[float]:
        """C_pẋ + G_p (closed form, docs/design.md §2.1) in plain floats."""
        return rigid_body_bias(self._m, self._g, r, Iw, self._tw[3:])

    # -- compiled backend ------------------------------------------------------------------
    def _load_constants(self) -> None:
        """The kernel's constants array from the preset, the seeded friction and the body."""
        if not self._leg_consts:
            return  # reset() fills the legs; _set_body runs once before it
        k, c = self._kernel, self._kc
        e, p = self.effects, self.params
        c[k.C_LEGS : k.C_LEGS + 48] = np.array(self._leg_consts, dtype=float).reshape(-1)
        c[k.C_MR] = self._mr
        c[k.C_IVR] = 1.0 / e.regularisation_velocity
        c[k.C_IVS] = 1.0 / e.stribeck_velocity
        c[k.C_DIST] = e.screw_disturbance
        c[k.C_KA] = p.k_alpha
        c[k.C_KB] = e.brake_stiffness
        c[k.C_DB] = e.brake_damping
        c[k.C_KS] = e.end_stop_stiffness
        c[k.C_DS] = e.end_stop_damping
        c[k.C_QMIN] = p.leg_min
        c[k.C_QMAX] = p.leg_max
        c[k.C_M] = self._m
        c[k.C_G] = self._g
        c[k.C_D : k.C_D + 3] = self._d
        c[k.C_IC : k.C_IC + 9] = np.array(self._Ic_l, dtype=float).reshape(-1)
        c[k.C_IKF] = 1.0 / self._kf
        c[k.C_LI] = e.leg_inertia
        c[k.C_JC] = e.joint_friction
        c[k.C_JV] = e.joint_viscous_friction
        c[k.C_IJR] = 1.0 / e.joint_regularisation_velocity
        c[k.C_NQ] = e.noise_q
        c[k.C_NQD] = e.noise_qdot
        flags = k.F_STRIBECK if e.stribeck else 0
        if e.leg_inertia > 0.0 or e.joint_friction > 0.0 or e.joint_viscous_friction > 0.0:
            flags |= k.F_JOINTS
        if e.reuse_mass_matrix or e.reuse_kinematics:
            flags |= k.F_REUSE
        if e.reuse_kinematics:
            flags |= k.F_FREEZE
        if e.noise_q > 0.0 or e.noise_qdot > 0.0:
            flags |= k.F_NOISE
        self._kflags = flags

    def warm_up(self) -> float:
        """Compile (or load from the disk cache) the kernel on a scratch copy of the state;
        returns the seconds it took. The plant's state is untouched."""
        k = self._kernel
        if k is None:
            return 0.0
        t0 = time.perf_counter()
        st = self._kst.copy()
        scratch = [a.copy() for a in self.drive_side.arrays]
        info = k.step_period(
            st, self._kc, np.zeros(k.W_SIZE), np.zeros(6), np.zeros(6), 5e-4, self.substeps,
            k.F_NOISE, *scratch, np.zeros((1, 12)), 0,
        )  # fmt: skip
        k.joints(st, self._kc)
        elapsed = time.perf_counter() - t0
        logger.debug(
            "compiled hexapod plant ready in %.3f s (info %d, cache %s)",
            elapsed,
            info,
            k.cache_dir(),
        )
        return elapsed

    def _drive_torque(self, torques: np.ndarray, dt: float) -> np.ndarray:
        """The drive-side stage's torque for this period (non-finite commands are passed
        through unchanged, so the step refuses them as it would without the stage)."""
        tq = np.asarray(torques, dtype=float)
        if not np.all(np.isfinite(tq)):
            return tq
        return self.drive_side.torque(tq, self._q_true, self._qd_true, dt)

    def _step_compiled(self, torques: np.ndarray, dt: float, brake: np.ndarray | None) -> None:
        """:meth:`step` through the kernel; the state lives in ``self._kst``. One kernel
        call does the period and the measurement noise; the brake slots are cleared only
        when a brake was requested before."""
        k = self._kernel
        tq = self._ktorques
        tq[:] = torques
        if brake is None:
            if self._kbrk_set:
                self._kbrk.fill(0.0)
                self._kbrk_set = False
        else:
            self._kbrk[:] = brake
            self._kbrk_set = True
        flags = self._kflags | self._kstage | (k.F_TRACK if self.track_energy else 0)
        zi = self._zi
        if zi == _Z_BLOCK and self._knoisy:
            self._rng.standard_normal(out=self._zb)
            zi = self._zi = 0
        info = k.step_period(
            self._kst, self._kc, self._kwk, tq, self.external_force, dt, self.substeps, flags,
            *self._kds, self._zb, zi,
        )  # fmt: skip
        if info == -1:
            raise ValueError(f"torques {list(torques)} / external_force: must be finite")
        v = self._khead.tolist()  # S_P, S_R, S_TW, S_WORK are one block
        self._P, self._R, self._tw = v[0:3], v[3:12], v[12:18]
        self.work_motor, self.work_friction = v[18], v[19]
        if info != 0:
            raise FloatingPointError(f"hexapod plant: step matrix not positive (info={info})")
        self._t += dt
        if self._knoisy:
            self._zi = zi + 1
        if self.drive_side.measure_side:
            self._q_seen = self.drive_side.measured(self._q_meas)

    # -- dynamics ------------------------------------------------------------------------
    def step(self, torques: np.ndarray, dt: float, brake: np.ndarray | None = None) -> None:
        """Advance by ``dt`` under motor torques (N·m) held constant.

        ``brake[i]`` true clamps leg i (spring-damper anchored where it engaged).
        """
        if not dt > 0.0:
            raise ValueError(f"dt={dt!r}: must be > 0 s")
        if len(torques) != 6:
            raise ValueError(f"torques has {len(torques)} entries, expected 6")
        if self._kernel is not None:
            self._step_compiled(torques, dt, brake)
            return
        e = self.effects
        n = self.substeps
        h = dt / n
        if self.drive_side.torque_side:
            torques = self._drive_torque(torques, dt)
        ikf = 1.0 / self._kf
        F = [float(t) * ikf + x for t, x in zip(torques, self.external_force.tolist(), strict=True)]
        if not all(math.isfinite(f) for f in F):
            raise ValueError(f"torques {list(torques)} / external_force: must be finite")
        if brake is None:
            if any(self._brake_on):
                self._brake_on = [False] * 6
        else:
            qs = self._q_true.tolist()
            for i in range(6):
                on = bool(brake[i])
                if on and not self._brake_on[i]:
                    self._qlock[i] = qs[i]
                self._brake_on[i] = on
        kbh = e.brake_stiffness * h + e.brake_damping
        kb = e.brake_stiffness
        ks = e.end_stop_stiffness
        ksh = ks * h + e.end_stop_damping
        qmin, qmax = self.params.leg_min, self.params.leg_max
        mr = self._mr
        ivr = 1.0 / e.regularisation_velocity
        ivs = 1.0 / e.stribeck_velocity
        stribeck = e.stribeck
        dist = e.screw_disturbance
        ka = self.params.k_alpha
        reuse = e.reuse_mass_matrix or e.reuse_kinematics
        freeze = e.reuse_kinematics
        legs = self._leg_consts
        brake_on, qlock = self._brake_on, self._qlock
        track = self.track_energy
        buf = self._buf
        Jv = buf[:36].reshape(6, 6)
        Zv = buf[36:78].reshape(6, 7)
        bias_v = buf[78:84]
        P = self._P
        rows_k: list[tuple[float, ...]] = []
        qs_k: list[float] = []
        jds_k: list[float] = []
        bs_k: list[tuple[float, float, float]] = []
        swing = e.leg_inertia > 0.0 or e.joint_friction > 0.0 or e.joint_viscous_friction > 0.0
        if swing:
            li, jc, jv = e.leg_inertia, e.joint_friction, e.joint_viscous_friction
            ijr = 1.0 / e.joint_regularisation_velocity
            acc = np.zeros(16)
            cjs = [0.0] * 6
        for k in range(n):
            frozen = freeze and k > 0
            if k == 0 or not reuse:
                Mp, r, Iw = self._platform()
            r00, r01, _, r10, r11, _, r20, r21, _ = self._R
            px, py, pz = P
            vx, vy, vz, wx, wy, wz = tw = self._tw
            flat: list[float] = []
            zflat: list[float] = []
            if swing:
                acc[:] = 0.0
                bq: list[tuple[float, float, float, float]] = []
            if track:
                rec: list[tuple[float, float, float, float, float]] = []
            for i, (ax, ay, bx0, by0, fv, fc, fst, ph) in enumerate(legs):
                if frozen:
                    # J and J̇ẋ of the period's first substep; q follows q̇ = J ẋ
                    row = rows_k[i]
                    sx, sy, sz, cx, cy, cz = row
                    qd = sx * vx + sy * vy + sz * vz + cx * wx + cy * wy + cz * wz
                    q = qs_k[i] + h * qd
                    qs_k[i] = q
                    jd = jds_k[i]
                    bx, by, bz = bs_k[i]
                else:
                    bx, by, bz, _, _, _, q, iq, sx, sy, sz, cx, cy, cz = leg_state(
                        r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0
                    )
                    qd, jd = leg_rates(bx, by, bz, iq, sx, sy, sz, vx, vy, vz, wx, wy, wz)
                    row = (sx, sy, sz, cx, cy, cz)
                    flat += row
                    if freeze:
                        rows_k.append(row)
                        qs_k.append(q)
                        jds_k.append(jd)
                        bs_k.append((bx, by, bz))
                if swing:
                    cjs[i], kap, fq = leg_swing(
                        bx, by, bz, q, qd, vx, vy, vz, wx, wy, wz, li, jc, jv, ijr, h, acc
                    )
                    bq.append((bx, by, bz, q))
                # friction as a chord: level·tanh(q̇/v_r)/q̇ (→ level/v_r at rest)
                level = fc
                if stribeck:
                    x = qd * ivs
                    level += (fst - fc) * math.exp(-x * x)
                y = qd * ivr
                c = fv + (level * ivr * math.tanh(y) / y if abs(y) > 1e-8 else level * ivr)
                fi = F[i] - mr * jd
                if dist > 0.0:
                    fi -= dist * math.sin(ka * q + ph)
                if brake_on[i]:
                    c += kbh
                    fi -= kb * (q - qlock[i])
                if q < qmin:
                    c += ksh
                    fi -= ks * (q - qmin)
                elif q > qmax:
                    c += ksh
                    fi -= ks * (q - qmax)
                wi = mr + h * c
                # Δ-form: A Δẋ = Jᵀ h (f − c q̇) − h (C_pẋ + G_p); the rotor term cancels.
                zi = h * (fi - c * qd)
                if swing:  # the j jᵀ part of the leg's swing (leg_swing)
                    wi -= kap
                    zi += fq
                zflat += (wi * sx, wi * sy, wi * sz, wi * cx, wi * cy, wi * cz, zi)
                if track:
                    rec.append((c, fi, jd, qd, F[i]))
            bias = self._bias(r, Iw)
            if frozen:
                buf[36:] = zflat + bias
            else:
                buf[:] = flat + zflat + bias
            Q = Jv.T @ Zv
            A = Mp + Q[:, :6]
            rhs = Q[:, 6] - h * bias_v
            if swing:
                swing_matrix(acc, A, rhs)
            _, dtw, info = _dposv(A, rhs)
            if info != 0:
                raise FloatingPointError(f"hexapod plant: step matrix not positive (info={info})")
            new = [a + b for a, b in zip(tw, dtw.tolist(), strict=True)]
            if track:
                self._track(Jv, new, h, mr, rec)
                if swing:
                    self._track_swing(Jv, new, h, cjs, bq)
            self._advance(new, h)
        self._t += dt
        self._update_measurement()

    def _track(
        self,
        J: np.ndarray,
        tw: list[float],
        h: float,
        mr: float,
        rec: list[tuple[float, float, float, float, float]],
    ) -> None:
        """Energy counters of one substep, with the forces exactly as the scheme applied."""
        qd_new = (J @ np.array(tw)).tolist()
        for (c, fi, jd, _, F), qn in zip(rec, qd_new, strict=True):
            self.work_motor += h * F * qn
            # The scheme applies on the leg the force c·q̇⁺ + F_d + F_b, where
            # F_d + F_b = F − m_r J̇ẋ − f_i (the explicit part).
            self.work_friction += h * qn * (c * qn + F - mr * jd - fi)

    def _swing_rates(self, tw: Sequence[float]) -> list[float]:
        """ω_l² per leg (the legs' squared swing rates) at the current pose and ``tw``."""
        r00, r01, _, r10, r11, _, r20, r21, _ = self._R
        px, py, pz = self._P
        vx, vy, vz, wx, wy, wz = tw
        out = []
        for (ax, ay, _), (bx0, by0, _) in zip(self._A, self._B, strict=True):
            bx, by, bz, _, _, _, q, _, sx, sy, sz, cx, cy, cz = leg_state(
                r00, r01, r10, r11, r20, r21, px, py, pz, ax, ay, bx0, by0
            )
            qn = sx * vx + sy * vy + sz * vz + cx * wx + cy * wy + cz * wz
            out.append(leg_swing_rate2(bx, by, bz, q, qn, *tw))
        return out

    def _track_swing(
        self,
        J: np.ndarray,
        tw: list[float],
        h: float,
        cjs: list[float],
        bq: list[tuple[float, float, float, float]],
    ) -> None:
        """Work of the passive-joint friction over one substep at the new twist, with the
        joints' b and q the friction was evaluated at (as the kernel)."""
        for cj, (bx, by, bz, q), qn in zip(cjs, bq, (J @ np.array(tw)).tolist(), strict=True):
            self.work_friction += h * cj * leg_swing_rate2(bx, by, bz, q, qn, *tw)

    def _advance(self, tw: list[float], h: float) -> None:
        """Pose update with the new twist: P += h v, R ← exp(h ω̂) R (Rodrigues)."""
        self._tw = tw
        vx, vy, vz, wx, wy, wz = tw
        P = self._P
        P[0] += h * vx
        P[1] += h * vy
        P[2] += h * vz
        th = h * math.sqrt(wx * wx + wy * wy + wz * wz)
        if th < 1e-15:
            return
        s = math.sin(th) / th * h
        c = (1.0 - math.cos(th)) / (th * th) * h * h
        # E = I + s ω̂ + c ω̂²
        xx, yy, zz = wx * wx, wy * wy, wz * wz
        e00 = 1.0 - c * (yy + zz)
        e11 = 1.0 - c * (xx + zz)
        e22 = 1.0 - c * (xx + yy)
        e01 = -s * wz + c * wx * wy
        e10 = s * wz + c * wx * wy
        e02 = s * wy + c * wx * wz
        e20 = -s * wy + c * wx * wz
        e12 = -s * wx + c * wy * wz
        e21 = s * wx + c * wy * wz
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._R
        self._R = [
            e00 * r00 + e01 * r10 + e02 * r20,
            e00 * r01 + e01 * r11 + e02 * r21,
            e00 * r02 + e01 * r12 + e02 * r22,
            e10 * r00 + e11 * r10 + e12 * r20,
            e10 * r01 + e11 * r11 + e12 * r21,
            e10 * r02 + e11 * r12 + e12 * r22,
            e20 * r00 + e21 * r10 + e22 * r20,
            e20 * r01 + e21 * r11 + e22 * r21,
            e20 * r02 + e21 * r12 + e22 * r22,
        ]

    def _update_measurement(self) -> None:
        e = self.effects
        if self._kernel is not None:  # the kernel has written (q, q̇) into its state
            if self._knoisy:
                if self._zi == _Z_BLOCK:
                    self._rng.standard_normal(out=self._zb)
                    self._zi = 0
                self._kernel.add_noise(self._kst, self._kc, self._zb, self._zi)
                self._zi += 1
            if self.drive_side.measure_side:
                self._q_seen = self.drive_side.measured(self._q_meas)
            return
        noisy = e.noise_q > 0.0 or e.noise_qdot > 0.0
        qs, qds = self._joints()
        self._q_true = np.array(qs)
        self._qd_true = np.array(qds)
        if noisy:
            z = self._rng.standard_normal(12)
            self._q_meas = self._q_true + e.noise_q * z[:6]
            self._qd_meas = self._qd_true + e.noise_qdot * z[6:]
        else:
            self._q_meas = self._q_true
            self._qd_meas = self._qd_true
        if self.drive_side.measure_side:
            self._q_seen = self.drive_side.measured(self._q_meas)

    def measure(self) -> JointSample:
        """Leg lengths q = IK(X) and rates q̇ = J ẋ now, plus measurement noise, through
        the drive-side stage's compliance and encoder resolution when they are on."""
        q = self._q_seen if self.drive_side.measure_side else self._q_meas
        return JointSample(q=q.copy(), qdot=self._qd_meas.copy())

    def truth(self) -> PlantTruth:
        """Noise-free joints, true pose and twist, and the energy counters."""
        return PlantTruth(
            t=self._t,
            q=self._q_true.copy(),
            qdot=self._qd_true.copy(),
            pose=self.pose(),
            twist=self.twist(),
            extra={
                "moving_mass": self._m,
                "work_motor": self.work_motor,
                "work_friction": self.work_friction,
            },
        )

    # -- diagnostics (not real-time) -----------------------------------------------------
    def energy(self) -> float:
        """Kinetic (platform + reflected rotors) + potential energy now (J, leg side)."""
        Mp, r, _ = self._platform()
        tw = np.array(self._tw)
        kin = 0.5 * float(tw @ Mp @ tw) + 0.5 * self._mr * float(self._qd_true @ self._qd_true)
        kin += 0.5 * self.effects.leg_inertia * sum(self._swing_rates(self._tw))
        return kin + self._m * self._g * (self._P[2] + r[2])

    def friction_force(self, qdot: np.ndarray) -> np.ndarray:
        """The true friction force per leg (N) at leg rates ``qdot``."""
        e = self.effects
        level = self.fc.copy()
        if e.stribeck:
            level = level + (self.fst - self.fc) * np.exp(-((qdot / e.stribeck_velocity) ** 2))
        return self.fv * qdot + level * np.tanh(qdot / e.regularisation_velocity)

    def pose_acceleration(self, torques: np.ndarray) -> np.ndarray:
        """ẍ of the continuous model at the current state (explicit friction, no brake).

        Solves (M_p + m_r JᵀJ) ẍ = Jᵀ(Γ/k_f − F_f(q̇) − F_d − m_r J̇ẋ) − C_pẋ − G_p.
        """
        rows, qs, qds, jds = self._legs()
        J = np.array(rows)
        Mp, r, Iw = self._platform()
        bias = np.array(self._bias(r, Iw))
        qd = np.array(qds)
        f = (
            np.asarray(torques, float) / self._kf
            - self.friction_force(qd)
            - self._mr * np.array(jds)
        )
        e = self.effects
        if e.screw_disturbance > 0:
            f -= e.screw_disturbance * np.sin(self.params.k_alpha * np.array(qs) + self.phases)
        return np.linalg.solve(Mp + self._mr * J.T @ J, J.T @ f - bias)
