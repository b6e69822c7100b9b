"""The plant effects of docs/design.md §2.1 / §2.4, one by one: each switches off at 0,
does what its parameter says in numbers, and a run is bit-identical for a seed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drive_emulator.plants.drive_side import DriveSide, DriveSideEffects
from drive_emulator.plants.hexapod import HexapodPlant, effects_off
from drive_emulator.plants.machine_tool import MachineToolPlant
from hil.core.robots.hexapod.dynamics import HexapodModel
from hil.core.robots.hexapod.params import load_hexapod_preset
from hil.core.robots.machine_tool import load_preset

T = 0.5e-3
KA = 356.0  # rad/m


def _stage(**kw) -> DriveSide:
    s = DriveSide(DriveSideEffects(**kw), np.full(2, KA), np.full(2, 270.0))
    s.reset(0)
    return s


def _run(stage: DriveSide, cmds, q=None, qd=None) -> np.ndarray:
    q = np.zeros(2) if q is None else q
    qd = np.zeros(2) if qd is None else qd
    return np.array([stage.torque(np.full(2, c), q, qd, T).copy() for c in cmds])


def test_all_off_is_the_identity_and_not_called():
    e = DriveSideEffects()
    assert not e.torque_side and not e.measure_side
    p = load_hexapod_preset("mistral")
    plant = HexapodPlant(p, effects=effects_off(p.plant))
    assert not plant.drive_side.torque_side and not plant.drive_side.measure_side


def test_current_loop_reaches_63_percent_after_one_time_constant():
    periods = 40  # 1/(2π·bw) = 40 periods = 20 ms
    bw = 1.0 / (2.0 * math.pi * periods * T)
    s = _stage(current_loop_bandwidth=bw)
    for k in range(periods):
        s.torque(np.full(2, 1.0), np.zeros(2), np.zeros(2), T)
        if k == 0:
            # the period's mean torque: 1 − (1 − e^(−ω T))/(ω T)
            wt = 2 * math.pi * bw * T
            assert s.applied[0] == pytest.approx(1.0 - (1.0 - math.exp(-wt)) / wt, rel=1e-12)
    assert s.torque_state[0] == pytest.approx(1.0 - math.exp(-1.0), abs=1e-12)
    # a 2 kHz loop settles within the first 500 µs period (e^(−2π) left)
    fast = _stage(current_loop_bandwidth=2000.0)
    assert fast.torque(np.ones(2), np.zeros(2), np.zeros(2), T)[0] == pytest.approx(
        1.0 - (1.0 - math.exp(-2 * math.pi)) / (2 * math.pi), rel=1e-12
    )
    assert fast.torque_state[0] == pytest.approx(1.0 - math.exp(-2 * math.pi), rel=1e-12)


def test_transport_delay_one_cycle_and_a_fraction():
    cmds = [1.0, 2.0, 3.0, 4.0]
    assert _run(_stage(transport_delay=1.0), cmds)[:, 0].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert _run(_stage(transport_delay=2.0), cmds)[:, 0].tolist() == [0.0, 0.0, 1.0, 2.0]
    out = _run(_stage(transport_delay=0.25), cmds)[:, 0]
    assert out == pytest.approx([0.75, 1.75, 2.75, 3.75], abs=1e-15)  # switch at T/4
    assert _run(_stage(), cmds)[:, 0].tolist() == cmds  # off


def test_ripple_and_cogging_amplitudes_and_their_period_average():
    s = _stage(torque_ripple=0.1, ripple_periods=6)
    qs = np.linspace(0.0, 2 * math.pi / KA, 400)  # one motor revolution
    out = [s.torque(np.full(2, 2.0), np.full(2, q), np.zeros(2), T)[0] for q in qs]
    assert max(out) == pytest.approx(2.2, rel=1e-4) and min(out) == pytest.approx(1.8, rel=1e-4)
    c = _stage(cogging_torque=0.05, cogging_periods=36)
    out = [c.torque(np.zeros(2), np.full(2, q), np.zeros(2), T)[0] for q in qs]
    assert max(out) == pytest.approx(0.05, rel=1e-3) and min(out) == pytest.approx(-0.05, rel=1e-3)
    # one whole cogging period per servo period: the average is zero
    qd = 2 * math.pi / (36 * KA * T)
    assert abs(c.torque(np.zeros(2), np.zeros(2), np.full(2, qd), T)[0]) < 1e-15


def test_encoder_resolution_and_compliance():
    s = _stage(encoder_bits=12)
    step = 2 * math.pi / (2**12 * KA)
    q = np.array([0.123456789, -0.5])
    m = s.measured(q)
    assert np.allclose(m / step, np.round(m / step), atol=1e-6)  # whole counts
    assert np.abs(m - q).max() <= step / 2 + 1e-15
    k = _stage(axial_stiffness=1e8)
    k.torque(np.full(2, 3.7), np.zeros(2), np.zeros(2), T)
    # q + F/k with F = 270 N per N·m
    assert k.measured(np.zeros(2))[0] == pytest.approx(3.7 * 270.0 / 1e8, rel=1e-12)


def _hexapod_run(seed: int, **fields) -> tuple[np.ndarray, np.ndarray]:
    p = load_hexapod_preset("foehn")
    eff = dataclasses.replace(p.plant, **fields)
    plant = HexapodPlant(p, effects=eff, backend="compiled")
    plant.reset(seed)
    model = HexapodModel(p)
    G = model.joint_dynamics(model.home_pose(), np.zeros(6))[2]
    qm, qt = [], []
    for k in range(400):
        plant.step(G + 0.3 * np.sin(2 * np.pi * 4.0 * k * T + np.arange(6)), T)
        qm.append(plant.measure().q)
        qt.append(plant.truth().q)
    return np.array(qm), np.array(qt)


STRONG = dict(
    current_loop_bandwidth=500.0,
    torque_ripple=0.05,
    cogging_torque=0.2,
    encoder_bits=16,
    transport_delay=1.0,
    leg_inertia=2.0,
    joint_friction=2.0,
)


def test_each_effect_switches_off_and_a_seed_is_bit_deterministic():
    off = {k: 0 for k in STRONG}
    base_m, base_t = _hexapod_run(1, **off)
    for name, value in STRONG.items():
        m, t = _hexapod_run(1, **{**off, name: value})
        assert np.abs(t - base_t).max() > 1e-9 or np.abs(m - base_m).max() > 1e-9, name
    a = _hexapod_run(4, **STRONG)
    b = _hexapod_run(4, **STRONG)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = _hexapod_run(5, **STRONG)  # another seed draws other ripple/cogging phases
    assert not np.array_equal(a[1], c[1])


def test_leg_swing_inertia_and_joint_friction_keep_the_energy_balance():
    """Torque work = ΔE + dissipated work, with the legs' swing energy in E and the
    passive-joint friction's work in the dissipated part (implicit scheme: O(h))."""
    p = load_hexapod_preset("mistral")
    eff = dataclasses.replace(effects_off(p.plant), leg_inertia=20.0, joint_friction=5.0)
    plant = HexapodPlant(p, effects=eff)
    plant.track_energy = True
    model = HexapodModel(p)
    G = model.joint_dynamics(model.home_pose(), np.zeros(6))[2]
    plant.set_state(model.home_pose(), np.array([0.05, -0.03, 0.02, 0.02, 0.01, -0.03]))
    e0 = plant.energy()
    for _ in range(400):
        plant.step(G, T)
    de = plant.energy() - e0
    assert plant.work_friction > 0.0
    assert abs(de - (plant.work_motor - plant.work_friction)) < 0.02 * abs(plant.work_friction)
    # the swing inertia slows a push: less displacement than without it
    light = HexapodPlant(p, effects=effects_off(p.plant))
    heavy = HexapodPlant(p, effects=dataclasses.replace(effects_off(p.plant), leg_inertia=50.0))
    push = G + np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    for pl in (light, heavy):
        for _ in range(200):
            pl.step(push, T)
    d_light = np.abs(light.truth().q - light.model.ik(light.model.home_pose())).max()
    d_heavy = np.abs(heavy.truth().q - heavy.model.ik(heavy.model.home_pose())).max()
    assert d_heavy < 0.98 * d_light


def test_machine_tool_gets_the_drive_side_stage():
    p = load_preset()["machine_tool"]
    plain = MachineToolPlant(p)
    lagged = MachineToolPlant(p, drive_side=DriveSideEffects(transport_delay=1.0))
    tq = np.array([5.0, -5.0])
    for k in range(3):
        plain.step(tq if k else np.zeros(2), T)  # the command one cycle late, by hand
        lagged.step(tq, T)
    assert np.array_equal(lagged.measure().q, plain.measure().q)
    assert np.array_equal(lagged.truth().q, plain.truth().q)


def test_inprocess_encoder_hook_reports_the_drive_velocity():
    """The one-process harness reads the encoder as the drive does: whole counts, and the
    velocity as the difference of successive counts over the period (counts/s)."""
    from hil.apps.study_inprocess import encoder_quantizer

    dq = 2 * math.pi / 2**20 / KA
    hook = encoder_quantizer(KA, 2**20, T)
    q0, v = np.array([0.1, -0.2]), 0.0123  # m, m/s
    first = hook(q0, np.full(2, v))
    assert np.allclose(first[0] / dq, np.round(first[0] / dq), atol=1e-6)
    q1 = q0 + v * T
    _, vel = hook(q1, np.full(2, 99.0))  # the true rate is not what it reports
    expect = np.round((np.round(q1 / dq) - np.round(q0 / dq)) / T) * dq
    assert np.array_equal(vel, expect) and abs(vel[0] - v) < dq / T
