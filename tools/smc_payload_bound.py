#!/usr/bin/env python3
"""The payload the published SMC can hold on a hexapod (docs/design.md §3.1, §3.6a).

The SMC law Γ = M(q)(q̈_d + λė + K tanh(s/φ)) + C q̇ + G + Γ_f has no integral and no
position term beyond its boundary layer: at steady tracking (ė = 0, q̈ = q̈_d) what the
nominal model does not know, ΔΓ = ΔM q̈_d + ΔC q̇_d + ΔG (payload and the plant's leg-mass
lumps, applied in the plant as rigid bodies on the platform), must be produced by
M (K tanh(s/φ)), so the switching term needs

    v = M⁻¹ ΔΓ,   r = max_j |v_j| / K ≤ 1      (|tanh| < 1)

and s = φ atanh(v/K), e = s/λ. Above r = 1, s grows without bound and e drifts until the
following-error window stops the drive. This prints, with the nominal model and the
published λ, K (hil/presets/controllers.toml):

* per axis at the home pose: M_ii K (the torque of one saturated axis), Σ_j |M_ij| K
  (the largest torque the law can produce on axis i, all tanh saturated with the best
  signs) and Σ_j M_ij K (what it produces under a load equal on every leg, the case of
  a centred payload at home by symmetry);
* per payload mass: ΔG_i at home, r at home and the largest r along the scenario path
  (default FOEHN path E, sampled every ``--stride`` cycles, with ΔM q̈_d + ΔC q̇_d);
* the largest payload (steel cube at the platform centre, as in
  hil/presets/scenarios.toml) with r ≤ 1, without and with the plant's leg lumps.

Friction is left out: the true stiction and friction spread the law does not model
take some more of the same budget (docs/design.md §3.6a).

    python3 tools/smc_payload_bound.py [--robot foehn_calibrated] [--masses 100 150 200]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller_rt.controllers.common import batch_joint_dynamics, batch_kinematics
from controller_rt.controllers.registry import controller_preset
from controller_rt.trajectories.reference import build_reference
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.params import Body, HexapodParams, load_hexapod_preset

PERIOD = 0.0005
STEEL = 7850.0  # kg/m³, the density of the scenario cubes (100 kg: side 2 × 0.1168 m)


def steel_cube(mass: float) -> Body:
    """A steel cube of ``mass`` kg resting on the platform centre (as the scenarios')."""
    side = (mass / STEEL) ** (1.0 / 3.0)
    i = mass * side * side / 6.0
    return Body(mass, np.array([0.0, 0.0, side / 2.0]), np.diag([i, i, i]))


def leg_lumps(params: HexapodParams) -> list[Body]:
    """The leg-mass share the true plant lumps at the platform joints (docs/design.md §2.1)."""
    e = params.plant
    lump = e.leg_mass * e.leg_mass_platform_fraction
    return [Body.point(lump, b) for b in params.platform_joints] if lump > 0.0 else []


def smc_gains() -> tuple[float, float, float]:
    """(λ, K, φ) of the published SMC preset."""
    p = controller_preset("smc")
    return float(p["lam"]), float(p["k"]), float(p["phi"])


def demand_ratio(
    params: HexapodParams,
    bodies: Sequence[Body],
    pose: np.ndarray,
    qdot: np.ndarray,
    qddot: np.ndarray,
    k: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(r (N,), ΔΓ (N, 6)): r = max_j |(M⁻¹ΔΓ)_j| / K at N reference samples, where
    ΔΓ = (M_true − M) q̈_d + (C_true − C) q̇_d + G_true − G, true = nominal + ``bodies``."""
    nom = HexapodModel(params, backend="closed_form")
    true = HexapodModel(params, list(bodies), backend="closed_form")
    kin = batch_kinematics(nom, pose)
    tw = np.linalg.solve(kin["J"], qdot[..., None])[..., 0]
    M, C, G = batch_joint_dynamics(nom, pose, tw, kin)
    Mt, Ct, Gt = batch_joint_dynamics(true, pose, tw, kin)
    dgam = np.einsum("nij,nj->ni", Mt - M, qddot) + (Ct - C) + (Gt - G)
    v = np.linalg.solve(M, dgam[..., None])[..., 0]
    return np.max(np.abs(v), axis=1) / k, dgam


def held_mass(
    ratio_of_mass: Callable[[float], float], lo: float = 0.0, hi: float = 2000.0
) -> float:
    """The mass (kg) at which ``ratio_of_mass`` reaches 1 (bisection; r grows with m)."""
    if ratio_of_mass(lo) > 1.0:
        return 0.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if ratio_of_mass(mid) > 1.0:
            hi = mid
        else:
            lo = mid
    return lo


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="tools/smc_payload_bound.py",
        description="Largest payload the published SMC holds (docs/design.md §3.1, §3.6a).",
    )
    ap.add_argument(
        "--robot", default="foehn_calibrated", help="hexapod preset (default %(default)s)"
    )
    ap.add_argument("--path", default="foehn_path_e", help="reference path (default %(default)s)")
    ap.add_argument(
        "--masses", type=float, nargs="*", default=[100.0, 150.0, 200.0], help="payloads, kg"
    )
    ap.add_argument("--stride", type=int, default=50, help="path samples every N cycles")
    ap.add_argument(
        "--duration", type=float, default=None, help="first s of the path only (default: all)"
    )
    args = ap.parse_args(argv)

    params = load_hexapod_preset(args.robot)
    lam, k, phi = smc_gains()
    nom = HexapodModel(params)
    home = np.asarray(nom.home_pose(), dtype=float)
    M, _, _ = nom.joint_dynamics(home, np.zeros(6))
    lumps = leg_lumps(params)
    ref = build_reference(args.path, nom, PERIOD, duration=args.duration)
    sl = slice(None, None, max(1, args.stride))
    assert ref.pose is not None  # a Cartesian path always carries its poses
    pose, qd, qdd = ref.pose[sl], ref.qdot[sl], ref.qddot[sl]
    zero = np.zeros((1, 6))

    print(f"robot {args.robot}, SMC λ = {lam:g} 1/s, K = {k:g} m/s², φ = {phi * 1e3:g} mm/s")
    print(f"leg lumps of the plant: {len(lumps)} × {lumps[0].mass if lumps else 0:.3f} kg")
    print("home pose, per axis (N·m):")
    print("  M_ii K      " + " ".join(f"{v:7.4f}" for v in np.diag(M) * k))
    print("  Σ|M_ij| K   " + " ".join(f"{v:7.4f}" for v in np.abs(M).sum(axis=1) * k))
    print("  Σ M_ij K    " + " ".join(f"{v:7.4f}" for v in M.sum(axis=1) * k))
    print(f"path {args.path}: {pose.shape[0]} samples over {ref.t[-1]:.1f} s")
    head = (
        f"{'payload':>9s} {'ΔG_i home N·m':>14s} {'r home':>7s} {'r path max':>10s} "
        f"{'+lumps home':>11s} {'+lumps path':>11s} {'at t s':>6s}"
    )
    print(head)
    print("-" * len(head))
    for m in args.masses:
        b = [steel_cube(m)] if m > 0 else []
        r0, dg0 = demand_ratio(params, b, home[None], zero, zero, k)
        rp, _ = demand_ratio(params, b, pose, qd, qdd, k)
        r0l, _ = demand_ratio(params, b + lumps, home[None], zero, zero, k)
        rpl, _ = demand_ratio(params, b + lumps, pose, qd, qdd, k)
        print(
            f"{m:7.1f}kg {np.max(dg0):14.4f} {r0[0]:7.3f} {np.max(rp):10.3f} "
            f"{r0l[0]:11.3f} {np.max(rpl):11.3f} {ref.t[sl][int(np.argmax(rpl))]:6.1f}"
        )

    def at_home(extra: list[Body]) -> Callable[[float], float]:
        def f(m: float) -> float:
            b = ([steel_cube(m)] if m > 0 else []) + extra
            return float(demand_ratio(params, b, home[None], zero, zero, k)[0][0]) if b else 0.0

        return f

    def on_path(extra: list[Body]) -> Callable[[float], float]:
        def f(m: float) -> float:
            b = ([steel_cube(m)] if m > 0 else []) + extra
            return float(np.max(demand_ratio(params, b, pose, qd, qdd, k)[0])) if b else 0.0

        return f

    print("largest payload held (r ≤ 1), kg:")
    print(f"  home, payload alone        {held_mass(at_home([])):7.1f}")
    print(f"  home, with the leg lumps   {held_mass(at_home(lumps)):7.1f}")
    print(f"  path, payload alone        {held_mass(on_path([])):7.1f}")
    print(f"  path, with the leg lumps   {held_mass(on_path(lumps)):7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
