"""The true hexapod plant: gravity, stiction, brake, energy, seeds, model agreement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drive_emulator.plants.hexapod import HexapodPlant, effects_off
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.params import Body, load_hexapod_preset

T = 0.5e-3  # 2 kHz servo period
NAMES = ("mistral", "foehn")
PAYLOAD = Body(100.0, np.array([0.2, 0.0, 0.1]), np.diag([5.0, 5.0, 5.0]))


def _gravity_torque(params, payloads=()):
    m = HexapodModel(params, payloads)
    return m.joint_dynamics(m.home_pose(), np.zeros(6))[2]


@pytest.mark.parametrize("name", NAMES)
def test_holds_still_at_home_under_nominal_gravity_torque(name):
    """All effects on: leg masses, friction error and the screw force are unknown to G,
    and stiction holds the difference without chattering."""
    p = load_hexapod_preset(name)
    plant = HexapodPlant(p)
    plant.reset(7)
    G = _gravity_torque(p)
    q0 = plant.truth().q
    qd = []
    for _ in range(2000):  # 1 s
        plant.step(G, T)
        qd.append(plant.truth().qdot)
    qd = np.array(qd)
    assert np.abs(plant.truth().q - q0).max() < 2e-6  # m
    assert np.abs(qd).max() < 5e-6  # m/s: creep below a few regularisation velocities
    # no chattering: after the first period the leg rates do not change sign
    signs = np.sign(qd[1:])
    assert np.all(signs[1:] == signs[:-1])


@pytest.mark.parametrize("name", NAMES)
def test_falls_with_torque_off_and_no_brake(name):
    p = load_hexapod_preset(name)
    plant = HexapodPlant(p)
    plant.reset(0)
    z0 = plant.truth().pose[2]
    for _ in range(400):  # 0.2 s
        plant.step(np.zeros(6), T)
    tr = plant.truth()
    assert z0 - tr.pose[2] > 0.005  # it sinks (m)
    assert tr.twist[2] < -0.05  # and is still accelerating downwards (m/s)
    assert np.all(tr.qdot < -0.05)  # every leg is being pushed in


def test_falling_platform_comes_to_rest_on_the_end_stops():
    p = load_hexapod_preset("foehn")
    plant = HexapodPlant(p)
    plant.reset(0)
    for _ in range(3000):  # 1.5 s
        plant.step(np.zeros(6), T)
    tr = plant.truth()
    # the legs sit on the lower stops, deflected by the weight only (µm), at rest
    assert np.all(tr.q < p.leg_min) and np.all(tr.q > p.leg_min - 1e-4)
    assert np.abs(tr.qdot).max() < 1e-4


@pytest.mark.parametrize("name", NAMES)
def test_brake_holds_with_torque_off(name):
    p = load_hexapod_preset(name)
    plant = HexapodPlant(p, [PAYLOAD])
    plant.reset(0)
    q0 = plant.truth().q
    for _ in range(1000):
        plant.step(np.zeros(6), T, brake=np.ones(6, dtype=bool))
    assert np.abs(plant.truth().q - q0).max() < 1e-5  # clamp deflection (m)
    # releasing the brakes lets it fall
    for _ in range(400):
        plant.step(np.zeros(6), T, brake=np.zeros(6, dtype=bool))
    assert np.all(plant.truth().q - q0 < -1e-3)


def test_one_braked_leg_stays_while_others_move():
    p = load_hexapod_preset("foehn")
    plant = HexapodPlant(p)
    plant.reset(0)
    q0 = plant.truth().q
    brake = np.array([True, False, False, False, False, False])
    for _ in range(200):
        plant.step(np.zeros(6), T, brake=brake)
    dq = plant.truth().q - q0
    assert abs(dq[0]) < 1e-5
    assert np.abs(dq[1:]).max() > 1e-3


def _drive(plant, params, n, payloads=()):
    G = _gravity_torque(params, payloads)
    w = 2 * np.pi * np.array([1.0, 1.3, 1.7, 2.1, 2.5, 2.9])
    for k in range(n):
        plant.step(G * 1.3 + 1.5 * np.sin(w * k * T), T)


def _energy_mismatch(substeps):
    p = load_hexapod_preset("mistral")
    eff = dataclasses.replace(effects_off(p.plant), substeps=substeps)
    plant = HexapodPlant(p, [PAYLOAD], effects=eff)
    plant.track_energy = True
    plant.reset(1)
    e0 = plant.energy()
    _drive(plant, p, 1000, [PAYLOAD])
    assert np.ptp(plant.truth().pose[:3] - plant.model.home_pose()[:3]) > 0.05  # it moved (m)
    de = plant.energy() - e0
    work = plant.work_motor - plant.work_friction
    return abs(de - work) / (abs(plant.work_motor) + abs(plant.work_friction))


def test_energy_balance():
    """ΔE = W_motor − W_friction along a large open-loop motion, to first order in h."""
    m4, m12 = _energy_mismatch(4), _energy_mismatch(12)
    # measured: 1.9e-4 of the work at 4 substeps, 6.6e-5 at 12 (first-order scheme)
    assert m4 < 1e-3
    assert m12 < 0.5 * m4


def test_energy_is_conserved_without_friction():
    p = load_hexapod_preset("foehn")
    eff = effects_off(p.plant)
    params = dataclasses.replace(p, viscous_friction=0.0, dry_friction=0.0)
    plant = HexapodPlant(params, effects=eff)
    plant.track_energy = True
    plant.reset(0)
    home = plant.model.home_pose()
    plant.set_state(home, np.array([0.05, -0.03, 0.02, 0.2, -0.1, 0.3]))
    e0 = plant.energy()
    G = _gravity_torque(params)
    for _ in range(1000):
        plant.step(G, T)
    assert abs(plant.work_friction) < 1e-12
    # measured: ΔE = 7.0332 J against W = 7.0335 J
    assert abs(plant.work_motor) > 1.0
    assert abs(plant.energy() - e0 - plant.work_motor) < 1e-3 * abs(plant.work_motor)


@pytest.mark.parametrize("name", NAMES)
def test_plant_dynamics_match_model_inverse_dynamics(name):
    """With the effects off, Γ = model inverse dynamics produces the model's ẍ."""
    p = load_hexapod_preset(name)
    plant = HexapodPlant(p, [PAYLOAD], effects=effects_off(p.plant))
    model = HexapodModel(p, [PAYLOAD])
    rng = np.random.default_rng(5)
    for _ in range(5):
        X = model.home_pose() + rng.uniform(-0.05, 0.05, 6)
        tw = rng.uniform(-0.3, 0.3, 6)
        if np.abs(model.jacobian(X) @ tw).min() < 0.02:
            continue  # keep |q̇| ≫ both friction smoothing velocities
        twd = rng.uniform(-2.0, 2.0, 6)
        plant.set_state(X, tw)
        gam = model.inverse_dynamics(X, tw, twd)
        np.testing.assert_allclose(plant.pose_acceleration(gam), twd, rtol=0, atol=1e-8)


def test_substep_and_mass_matrix_reuse_accuracy():
    """Default integration (4 substeps, M_p once per period) against 32 substeps, and the
    cheaper reuse_kinematics option against the default."""
    p = load_hexapod_preset("mistral")
    base = effects_off(p.plant)

    def run(**kw):
        plant = HexapodPlant(p, [PAYLOAD], effects=dataclasses.replace(base, **kw))
        plant.reset(0)
        model = HexapodModel(p, [PAYLOAD])
        home = model.home_pose()
        G = _gravity_torque(p, [PAYLOAD])
        q_d0 = model.ik(home)
        out = []
        for k in range(600):
            t = k * T
            a = np.sin(4 * np.pi * t)
            X_d = home + np.array([0.01 * a, 0.0, 0.01 * np.sin(2 * np.pi * t), 0.02 * a, 0, 0])
            s = plant.measure()
            e = model.ik(X_d) - s.q
            # a stiff joint PD around gravity compensation (test harness, not a controller)
            plant.step(G + 8550.0 * e - 56.5 * s.qdot, T)
            out.append(s.q - q_d0)
        return np.array(out)

    ref = run(substeps=32, reuse_mass_matrix=False)
    default = run(substeps=4, reuse_mass_matrix=True)
    no_reuse = run(substeps=4, reuse_mass_matrix=False)
    frozen = run(substeps=4, reuse_kinematics=True)
    amp = np.abs(ref).max()
    assert amp > 5e-3  # legs move by several mm
    err_default = np.abs(default - ref).max()
    err_reuse = np.abs(default - no_reuse).max()
    # measured: 8.0 µm on a 30.9 mm motion for the default; 1.5 nm from the M_p reuse
    # alone; reuse_kinematics moves it by 2.4 µm (5.9 µm from the reference)
    assert err_default < 1e-3 * amp
    assert err_reuse < 1e-6 * amp
    assert np.abs(frozen - ref).max() < 1e-3 * amp
    assert np.abs(frozen - default).max() < 2e-4 * amp


def test_deterministic_for_a_seed_and_different_for_another():
    p = load_hexapod_preset("foehn")

    def run(seed):
        plant = HexapodPlant(p)
        plant.reset(seed)
        qs = []
        for _ in range(50):
            plant.step(np.full(6, 0.5), T)
            qs.append(plant.measure().q)
        return np.array(qs), plant

    a, pa = run(3)
    b, _ = run(3)
    c, pc = run(4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0
    assert not np.array_equal(pa.fc, pc.fc)  # friction errors drawn from the seed
    # the noise is small and centred on the true leg lengths
    tr = pa.truth()
    assert 0 < np.abs(pa.measure().q - tr.q).max() < 10 * p.plant.noise_q
    # repeated measurements within one period agree
    np.testing.assert_array_equal(pa.measure().q, pa.measure().q)


def test_friction_errors_within_bounds_and_effects_switch_off():
    p = load_hexapod_preset("mistral")
    plant = HexapodPlant(p)
    for seed in range(5):
        plant.reset(seed)
        rel = plant.fc / p.dry_friction - 1.0
        assert np.abs(rel).max() <= p.plant.friction_error
        assert np.abs(plant.fv / p.viscous_friction - 1.0).max() <= p.plant.friction_error
    off = HexapodPlant(p, effects=effects_off(p.plant))
    off.reset(3)
    np.testing.assert_array_equal(off.fc, p.dry_friction)
    np.testing.assert_array_equal(off.measure().q, off.truth().q)
    assert off.body.mass == p.platform_mass
    assert plant.body.mass == pytest.approx(
        p.platform_mass + 6 * p.plant.leg_mass * p.plant.leg_mass_platform_fraction
    )


def test_payload_change_mid_run():
    p = load_hexapod_preset("mistral")
    plant = HexapodPlant(p)
    plant.reset(0)
    G0 = _gravity_torque(p)
    for _ in range(200):
        plant.step(G0, T)
    z_before = plant.truth().pose[2]
    heavy = [Body(184.0)]
    plant.set_payloads(heavy)
    for _ in range(400):
        plant.step(G0, T)
    assert z_before - plant.truth().pose[2] > 1e-3  # the unknown payload pulls it down
    # with the payload's gravity torque it holds again
    z1 = plant.truth().pose[2]
    plant.set_state(plant.truth().pose, np.zeros(6))
    G1 = _gravity_torque(p, heavy)
    for _ in range(400):
        plant.step(G1, T)
    assert abs(plant.truth().pose[2] - z1) < 1e-5


def test_truth_and_measure_agree_with_ik():
    p = load_hexapod_preset("mistral")
    plant = HexapodPlant(p, effects=effects_off(p.plant))
    model = HexapodModel(p)
    X = model.home_pose() + np.array([0.01, -0.02, 0.03, 0.02, 0.01, -0.03])
    tw = np.array([0.1, 0.0, -0.1, 0.2, 0.1, 0.0])
    plant.set_state(X, tw)
    tr = plant.truth()
    np.testing.assert_allclose(tr.pose, X, atol=1e-14)
    np.testing.assert_allclose(tr.q, model.ik(X), atol=1e-14)
    np.testing.assert_allclose(tr.qdot, model.jacobian(X) @ tw, atol=1e-14)
    np.testing.assert_allclose(plant.measure().q, tr.q)
    assert plant.n_axes == 6
    assert plant.k_alpha.shape == plant.rated_torque.shape == plant.max_torque.shape == (6,)
    assert plant.time == 0.0
    plant.step(np.zeros(6), T)
    assert plant.time == T


def test_external_leg_force_and_bad_torques():
    p = load_hexapod_preset("foehn")
    plant = HexapodPlant(p)
    plant.reset(0)
    G = _gravity_torque(p)
    q0 = plant.truth().q
    # 300 N pushing leg 2 in: more than its stiction margin, so it moves in
    plant.external_force[2] = -300.0
    for _ in range(200):
        plant.step(G, T)
    assert plant.truth().q[2] - q0[2] < -1e-4
    plant.reset(0)
    assert np.all(plant.external_force == 0.0)
    with pytest.raises(ValueError, match="must be finite"):
        plant.step(np.array([np.nan, 0, 0, 0, 0, 0]), T)
    with pytest.raises(ValueError, match="dt="):
        plant.step(G, 0.0)
