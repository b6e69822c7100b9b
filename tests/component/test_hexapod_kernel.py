"""The compiled hexapod plant against the pure-Python reference (drive_emulator.plants.hexapod).

Both backends step the same preset, seed and torques side by side; the compiled kernel
groups the 6x6 products and the solve differently from BLAS/LAPACK, so they agree to
rounding, not bit for bit: the bound is 1e-12 absolute, in m for leg lengths and platform
position and in rad for the angles, at every period of smooth motion, brake engagement
and rest on the end stops. While the legs land one after another on their stops the
impacts amplify any rounding difference for a few hundred periods (the Python plant on
another BLAS would differ as much from itself): there the gap reached 1.1e-12 m and
decayed back to 1e-14 m, measured below.
"""

from __future__ import annotations

import numpy as np
import pytest

from drive_emulator.plants.hexapod import HexapodPlant
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.params import Body, load_hexapod_preset

T = 0.5e-3
TOL = 1e-12  # m (q, position), rad (angles): absolute
PAYLOAD = Body(100.0, np.array([0.2, 0.0, 0.1]), np.diag([5.0, 5.0, 5.0]))


def _pair(name: str, seed: int, payloads=()) -> tuple[HexapodPlant, HexapodPlant]:
    p = load_hexapod_preset(name)
    ref = HexapodPlant(p, payloads, backend="python")
    fast = HexapodPlant(p, payloads, backend="compiled")
    for plant in (ref, fast):
        plant.reset(seed)
        plant.track_energy = True
    return ref, fast


def _gap(ref: HexapodPlant, fast: HexapodPlant) -> float:
    a, b = ref.truth(), fast.truth()
    ma, mb = ref.measure(), fast.measure()
    return max(
        float(np.abs(a.q - b.q).max()),
        float(np.abs(a.pose - b.pose).max()),
        float(np.abs(ma.q - mb.q).max()),
        abs(a.t - b.t),
    )


def test_compiled_matches_reference_over_a_moving_trajectory():
    """4000 periods (2 s) of torques that move every leg by centimetres, with a payload
    (kept off the end stops: resting on some stops while sliding on others the platform
    rocks, and there rounding differences grow by ~10x per period in either backend)."""
    p = load_hexapod_preset("mistral")
    ref, fast = _pair("mistral", 3, [PAYLOAD])
    model = HexapodModel(p, [PAYLOAD])
    G = model.joint_dynamics(model.home_pose(), np.zeros(6))[2]
    amp = 0.1 * p.rated_torque
    freq = np.array([3.7, 4.1, 4.3, 4.7, 5.9, 5.3])  # Hz
    q0 = ref.truth().q
    worst = 0.0
    span = np.zeros(6)
    for k in range(4000):
        tq = G + amp * np.sin(2 * np.pi * freq * k * T)
        ref.step(tq, T)
        fast.step(tq, T)
        worst = max(worst, _gap(ref, fast))
        span = np.maximum(span, np.abs(ref.truth().q - q0))
    assert np.all(span > 1e-3), span  # every leg moved by more than a millimetre
    assert worst < TOL, worst
    assert abs(ref.work_motor - fast.work_motor) < 1e-9 * max(1.0, abs(ref.work_motor))
    assert abs(ref.work_friction - fast.work_friction) < 1e-9 * max(1.0, abs(ref.work_friction))
    assert np.abs(ref.twist() - fast.twist()).max() < 1e-9  # m/s, rad/s


def test_compiled_matches_reference_through_brakes_and_end_stops():
    """Brakes on half the legs with torque off, released, then a fall onto the stops."""
    p = load_hexapod_preset("foehn")
    ref, fast = _pair("foehn", 5)
    worst = landing = 0.0
    half = np.array([True, False, True, False, True, False])
    for k in range(4500):
        brake = half if k < 1000 else np.zeros(6, dtype=bool)
        if 1000 <= k < 1200:
            brake = np.ones(6, dtype=bool)  # all engaged: new anchors where they are
        ref.step(np.zeros(6), T, brake)
        fast.step(np.zeros(6), T, brake)
        gap = _gap(ref, fast)
        if 2600 <= k < 2900:  # the last legs land on their stops
            landing = max(landing, gap)
        else:
            worst = max(worst, gap)
        if k == 999:
            braked = ref.truth().q
    tr = fast.truth()
    assert np.all(tr.q < p.leg_min)  # on the lower end stops
    assert np.abs(tr.qdot).max() < 1e-5  # at rest
    assert np.abs(braked - ref.truth().q).max() > 1e-3  # the unbraked legs fell meanwhile
    assert worst < TOL, worst
    assert landing < 1e-11, landing
    assert _gap(ref, fast) < 1e-13


def test_compiled_rejects_non_finite_torque_and_keeps_its_state():
    _, fast = _pair("mistral", 0)
    before = fast.truth().q
    with pytest.raises(ValueError, match="must be finite"):
        fast.step(np.array([np.nan, 0, 0, 0, 0, 0]), T)
    assert np.array_equal(fast.truth().q, before)
    with pytest.raises(ValueError, match="backend='numba'"):
        HexapodPlant(load_hexapod_preset("mistral"), backend="numba")
