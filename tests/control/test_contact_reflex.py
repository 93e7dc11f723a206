"""The contact reflex (hpfc_hil/control/contact_reflex.py) and the derived approach speed
(hpfc_hil/control/approach.py): the state machine on its own, the controller that runs
it, and the steel mount through the CAN stack."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from bus_helpers import bring_up, buses, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import Measurement, ProposedController, References, RefMode
from hpfc_hil.control.approach import ImpactModel, approach_speed, paper_speed
from hpfc_hil.control.contact_reflex import ContactReflex, ReflexParams, ReflexPhase
from hpfc_hil.control.friction import FrictionCompensation
from hpfc_hil.experiments.metrics import CONTACT_THRESHOLD_N, contact_losses
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import X0_REF, q0_reference, standard_phases
from sim_bus.plant_profiles import load_profile, plant_options
from sim_bus.pybullet_arm import PybulletArmPlant

TS = 1e-3


@pytest.fixture
def params(ctrl_cfg) -> ReflexParams:
    return ReflexParams.of(ctrl_cfg.force.reflex)


def test_it_fires_on_a_step_of_the_raw_force_in_that_cycle_and_not_on_the_noise(params):
    """5 s of the cell's noise at its declared σ (and an offset of 0.05 N) never fire it;
    a step of 0.5 N fires it in the cycle of the step's first reading."""
    rng = np.random.default_rng(7)
    r = ContactReflex(params, TS)
    noise = 0.05 + rng.normal(0.0, params.noise_sigma, 5000)
    assert all(r.update(float(f)) == 0.0 for f in noise)
    assert r.phase == ReflexPhase.ARMED and r.fired_at == -1
    want = 0.05 + max(params.threshold_sigma * params.noise_sigma, params.threshold_min)
    assert r.threshold == pytest.approx(want, abs=3e-3)
    assert r.update(0.55) == 1.0
    assert r.phase == ReflexPhase.BRAKING and r.fired_at == 5000


def test_a_noisier_cell_than_declared_raises_the_threshold_with_it(params):
    rng = np.random.default_rng(3)
    r = ContactReflex(params, TS)
    sigma = 2.5 * params.noise_sigma  # the first readings are judged by the declared σ
    assert all(r.update(float(f)) == 0.0 for f in rng.normal(0.0, sigma, 3000))
    assert r.threshold == pytest.approx(params.threshold_sigma * sigma, rel=0.1)


def test_the_brake_holds_then_hands_over_without_a_step(params):
    """Full weight for hold_time, then the weight falls by 1/release cycles per cycle to
    0: never a step larger than that, and TRACKING after."""
    r = ContactReflex(params, TS)
    for _ in range(100):
        r.update(0.0)
    weights = [r.update(3.0) for _ in range(2000)]
    hold, release = round(params.hold_time / TS), round(params.release_time / TS)
    assert weights[:hold] == [1.0] * hold
    steps = np.abs(np.diff(weights))
    assert steps.max() <= 1.0 / release + 1e-12
    assert weights[hold + release :] == [0.0] * (2000 - hold - release)
    assert r.phase == ReflexPhase.TRACKING


def test_a_start_in_contact_is_no_impact_and_a_lost_contact_re_arms(params):
    r = ContactReflex(params, TS)
    assert r.update(2.0) == 0.0 and r.phase == ReflexPhase.TRACKING
    for _ in range(round(params.rearm_time / TS)):
        r.update(0.0)
    assert r.phase == ReflexPhase.ARMED
    assert r.update(1.0) == 1.0


def _controller(robot, ctrl_cfg) -> tuple[ProposedController, tuple[float, float, float]]:
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    c = ProposedController(robot, ctrl_cfg.with_force(law="adaptive"))
    c.reset(q0)
    return c, q0


def test_the_controller_brakes_in_the_cycle_the_touch_is_read_and_re_arms_on_restart(robot, ctrl_cfg):
    """Two controllers fed the same approach (the joints moving at 0.01 rad/s): the one
    whose cycle k reads a touch puts out another torque in cycle k, against the motion;
    after a cycle out of force control its reflex is armed again."""
    a, q0 = _controller(robot, ctrl_cfg)
    b, _ = _controller(robot, ctrl_cfg)
    force = References(RefMode.FORCE, X=X0_REF, fx=2.0)
    for k in range(300):
        q = tuple(v + 1e-5 * k for v in q0)
        ta = a.update(Measurement(q, 0.0), force).tau
        tb = b.update(Measurement(q, 1.0 if k == 299 else 0.0), force).tau
    assert b.reflex.phase == ReflexPhase.BRAKING and b.reflex.fired_at == 299
    assert a.reflex.phase == ReflexPhase.ARMED
    # the brake: q̈ −= b q̇ with q̇ = 0.01 rad/s on every joint, J_n b q̇ less torque (to
    # 1 %: the force law saw the 1 N too, through its low-pass)
    b_rate = ctrl_cfg.force.reflex.brake_rate
    for i in range(3):
        brake = robot.nominal_inertia[i] * b_rate * 0.01
        assert ta[i] - tb[i] == pytest.approx(brake, rel=0.01)
    b.update(Measurement(q, 1.0), References(RefMode.WORKSPACE, X=X0_REF))
    assert b.reflex.phase == ReflexPhase.ARMED and b.reflex.fired_at == -1
    b.update(Measurement(q, 0.0), force)
    assert b.reflex.phase == ReflexPhase.ARMED


def test_the_impact_is_no_sample_of_the_contact_stiffness(robot, ctrl_cfg):
    """While the reflex brakes, the force law's K̂_e fit takes no sample: a 5 N impact
    read while x̂ moves leaves K̂_e at 0; the first reading after the hold enters it."""
    ctrl, q0 = _controller(robot, ctrl_cfg)
    force = References(RefMode.FORCE, X=X0_REF, fx=2.0)
    for k in range(100):
        ctrl.update(Measurement(tuple(v + 1e-5 * k for v in q0), 0.0), force)
    hold = round(ctrl_cfg.force.reflex.hold_time / TS)
    for k in range(hold):
        ctrl.update(Measurement(tuple(v + 1e-5 * (100 + k) for v in q0), 5.0), force)
        assert ctrl.reflex.phase == ReflexPhase.BRAKING
    assert ctrl.gain_law.k_e_hat == 0.0 and math.isnan(ctrl.gain_law.x_touch)
    ctrl.update(Measurement(tuple(v + 1e-5 * (100 + hold) for v in q0), 5.0), force)
    assert ctrl.reflex.phase == ReflexPhase.RELEASING
    assert not math.isnan(ctrl.gain_law.x_touch)


def test_the_derived_approach_speed_falls_as_the_declared_stiffness_rises(robot, ctrl_cfg):
    """v_a(K) strictly falls with K; at each, the impact model's peak is the impact force
    (until the paper's speed caps it, on the compliant contacts)."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    speeds = []
    for k in (1e3, 1e4, 1e5, 2.5e5, 1e6, 1e7):
        c = ProposedController(robot, ctrl_cfg.with_force(law="adaptive", max_contact_stiffness=k))
        v = c.derived_approach_speed(q0)
        model = c.impact_model(q0)
        cap = paper_speed(*c.gain_law.joint_loop, ctrl_cfg.force.gain_per_newton)
        if v < cap:
            assert model.peak_force(v) == pytest.approx(ctrl_cfg.force.impact_force, rel=1e-9)
        else:
            assert v == cap
        speeds.append(v)
    assert speeds[0] >= speeds[1]  # the cap may bind on both compliant ones
    assert all(a > b for a, b in itertools.pairwise(speeds[1:]))
    assert 0.008 < speeds[3] < 0.012  # the shipped class (a steel mount behind the gears): ~10 mm/s


def test_the_impact_model_solves_its_quadratic():
    m = ImpactModel(stiffness=2e5, threshold=0.1, delay=0.0035, stop_time_per_speed=0.5)
    v = m.fastest(15.0)
    assert 0.5 * 0.5 * v * v + 0.0035 * v == pytest.approx((15.0 - 0.1) / 2e5, rel=1e-12)
    assert m.fastest(0.05) == 0.0
    assert approach_speed(m, 15.0, cap=0.001) == 0.001


def test_the_paper_fit_run_declares_a_compliant_class_and_approaches_far_faster(robot, ctrl_cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    steel = ProposedController(robot, ctrl_cfg).derived_approach_speed(q0)
    paper = ProposedController(robot, ctrl_cfg.with_force(max_contact_stiffness=4e3)).derived_approach_speed(
        q0
    )
    assert paper > 10 * steel


@pytest.mark.parametrize("fx", [2.0, 5.0])
def test_the_steel_mount_through_the_can_stack_touches_fast_softly_and_settles(robot, ctrl_cfg, fx):
    """The issue's case, short: the steel-mount profile (flexible joints, the 1 MN/m cell,
    0.3 × J_n), the face 4.5 cm from X0_ref, the shipped controller.yaml, through frames:
    the touch within 5 s of force on, no contact loss after it (as metrics.py counts
    them), a raw peak ≤ 15 N, and the low-passed force within ±5 % of F_x^ref from 5 s
    after the touch to the end (measured: 2.054-2.060 N and 5.008-5.014 N)."""
    cfg = load_bus()
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    t_pos, t_force = 3.0, 11.0
    prof = load_profile("steel-mount")
    opts = dataclasses.replace(plant_options("steel-mount", reference_pose=q0), mount_from=t_pos)
    assert opts.mount_x - X0_REF[0] - opts.tip_radius == pytest.approx(0.045) and prof.contact_stiffness > 9e5
    with buses(2) as (mbus, ebus):
        plant = PybulletArmPlant(robot, opts)
        try:
            emu = emulator(ebus, cfg, plant)
            bring_up(mbus, emu, cfg)
            ctrl = ProposedController(robot, ctrl_cfg)
            run = run_over_bus(
                ctrl,
                ArmIO(mbus, cfg),
                standard_phases(q0, fx, t_pos, t_force),
                plant.arm,
                robot.sample_time,
                q0,
                pump=emu.service,
            )
        finally:
            plant.close()
    tr = run.trace
    force = tr.mode == int(RefMode.FORCE)
    f, ff = tr.force[force], tr.force_filtered[force]
    touching = f > CONTACT_THRESHOLD_N
    assert touching.any()
    first = int(np.argmax(touching))
    assert first * TS <= 5.0, f"touch {first * TS:.2f} s after force on"
    assert contact_losses(f, CONTACT_THRESHOLD_N, 20) == 0
    assert f.max() <= 15.0
    after = ff[first + 5000 :]
    assert len(after) > 500
    assert np.all(np.abs(after - fx) <= 0.05 * fx), (after.min(), after.max())
    assert not math.isnan(ctrl.approach_speed) and ctrl.reflex.fired_at == first


# --- the friction feed-forward ------------------------------------------------------------


def test_the_friction_estimate_is_the_idobs_disturbance_signed_as_the_motion():
    fc = FrictionCompensation(0.8, 0.01)
    for _ in range(500):
        fc.learn((0.05, -0.05, 0.0), (0.3, -0.25, 0.7))  # joint 3 still: not learnt
    assert fc.estimate == pytest.approx([0.3, 0.25, 0.0])
    tau = fc.torque((1.0, -1.0, 1.0))  # far above a_0: the whole share, signed as q̈^ref
    assert tau == pytest.approx((0.24, -0.2, 0.0), rel=1e-6)
    small = fc.torque((0.001, 0.0, 0.0))  # below a_0 it fades: tanh(0.1)
    assert small[0] == pytest.approx(0.24 * math.tanh(0.1)) and small[1] == 0.0
    fc.reset()
    assert fc.torque((1.0, 1.0, 1.0)) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="accepted: 0 <= share <= 1"):
        FrictionCompensation(1.5, 0.01)


def test_the_controller_learns_friction_on_the_approach_and_feeds_it_only_in_contact(robot, ctrl_cfg):
    ctrl, q0 = _controller(robot, ctrl_cfg)
    assert ctrl.friction is not None
    force = References(RefMode.FORCE, X=X0_REF, fx=2.0)
    for k in range(200):
        ctrl.update(Measurement(tuple(v + 1e-5 * k for v in q0), 0.0), force)
    assert ctrl.reflex.phase == ReflexPhase.ARMED and any(f != 0.0 for f in ctrl.friction.estimate)
    ctrl.update(Measurement(q0, 0.0), References(RefMode.WORKSPACE, X=X0_REF))
    assert ctrl.friction.estimate == [0.0, 0.0, 0.0]  # forgotten when force control ends
    off = ProposedController(robot, ctrl_cfg.with_force(friction_compensation=0.0))
    assert off.friction is None


def test_a_lighter_declared_arm_stops_sooner_in_the_model_and_approaches_faster(robot, ctrl_cfg):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    full = ProposedController(robot, ctrl_cfg.with_force(max_contact_stiffness=4e3))
    light = ProposedController(robot, ctrl_cfg.with_force(max_contact_stiffness=4e3, impact_inertia=0.47))
    assert light.impact_model(q0).stop_time_per_speed == pytest.approx(
        0.47 * full.impact_model(q0).stop_time_per_speed, rel=1e-12
    )
    assert light.derived_approach_speed(q0) > 1.3 * full.derived_approach_speed(q0)
