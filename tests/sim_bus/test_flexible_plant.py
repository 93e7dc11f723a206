"""The emulator's hardware physics: flexible harmonic-drive joints against the
two-mass model, the steel mount that cannot be passed, the load cell's resolution, the
named profiles, and the adaptive force loop through the CAN stack on a stiff contact."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from bus_helpers import bring_up, buses, emulator

from drivers.arm_io import ArmIO
from drivers.bus_config import load_bus
from hpfc_hil.control import RefMode, make_controller
from hpfc_hil.experiments.scenario import PlantCfg
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.flexible_joints import gear_damping, modal_frequencies, substeps_for
from sim_bus.plant_profiles import plant_options, profile_names
from sim_bus.pybullet_arm import PybulletArmPlant, PybulletOptions


@pytest.fixture(scope="module")
def q0(robot, ctrl_cfg):
    return q0_reference(robot, ctrl_cfg.ik.elbow)


QUIET = {"coulomb": (0.0, 0.0, 0.0), "viscous": (0.0, 0.0, 0.0), "force_noise": 0.0}


def _deflection_spectrum_peak(plant: PybulletArmPlant, joint: int, torque: float, cycles: int) -> float:
    """Step ``torque`` on one motor from rest; the frequency [Hz] of the largest peak of
    that joint's gear deflection θ - q (Hann window, zero-padded FFT, parabolic peak)."""
    tau = [0.0, 0.0, 0.0]
    tau[joint] = torque
    d = np.empty(cycles)
    for k in range(cycles):
        plant.step(tuple(tau))  # type: ignore[arg-type]
        d[k] = plant.rotor_state()[0][joint] - plant.joint_state()[0][joint]
    d = (d - d.mean()) * np.hanning(cycles)
    n = 16 * cycles
    spec = np.abs(np.fft.rfft(d, n))
    freq = np.fft.rfftfreq(n, plant.Ts)
    i = int(np.argmax(spec[5:])) + 5
    a, b, c = spec[i - 1], spec[i], spec[i + 1]
    return float(freq[i] + 0.5 * (a - c) / (a - 2 * b + c) * (freq[1] - freq[0]))


@pytest.mark.parametrize("joint, mode", [(0, 3), (2, 5)])
def test_a_torque_step_rings_at_the_two_mass_models_resonance(robot, q0, joint, mode):
    """Undamped flexible joints, no friction, no mount: a small torque step on a motor
    makes its gear ring at the six-mass linearisation's natural frequency (motor 1: the
    lowest flexible mode, about 50 Hz; motor 3: the highest, about 270 Hz) within 5 %."""
    opts = PybulletOptions(
        reference_pose=q0,
        joints="flexible",
        mount_x=None,
        gear_damping_ratio=0.0,
        steps_per_period=12,
        **QUIET,
    )
    plant = PybulletArmPlant(robot, opts)
    try:
        plant.reset(q0)
        want = float(plant.frequencies[mode])
        got = _deflection_spectrum_peak(plant, joint, 0.05, 400)
    finally:
        plant.close()
    assert got == pytest.approx(want, rel=0.05)


def test_one_physics_step_per_cycle_misses_the_highest_resonance(robot, q0):
    """The reason for the substeps: at one step per 1 ms cycle the 270 Hz mode comes out
    more than 5 % off; at the substeps the plant chooses (12 per period) it is within 5 %."""
    base = PybulletOptions(
        reference_pose=q0, joints="flexible", mount_x=None, gear_damping_ratio=0.0, **QUIET
    )
    out = {}
    for name, opts in (("one", base), ("auto", dataclasses.replace(base, steps_per_period=12))):
        plant = PybulletArmPlant(robot, opts)
        try:
            plant.reset(q0)
            out[name] = (
                _deflection_spectrum_peak(plant, 2, 0.05, 400),
                float(plant.frequencies[-1]),
                plant.substeps,
            )
        finally:
            plant.close()
    f_one, f_model, n_one = out["one"]
    f_auto, _, n_auto = out["auto"]
    assert n_one == 1 and n_auto == math.ceil(12 * f_model * robot.sample_time)
    assert abs(f_one / f_model - 1) > 0.05
    assert f_auto == pytest.approx(f_model, rel=0.05)


def test_the_encoder_sees_the_rotor_and_the_gear_passes_its_spring_torque(robot, q0):
    """Flexible: the drive's position is the motor side θ, not the link q; the gear torque
    is K (θ - q) + D (θ̇ - q̇). Rigid: the encoder sees the link and the gear passes nothing."""
    plant = PybulletArmPlant(
        robot,
        PybulletOptions(reference_pose=q0, joints="flexible", mount_x=None, steps_per_period=12, **QUIET),
    )
    try:
        plant.reset(q0)
        for _ in range(20):
            plant.step((1.0, -1.0, 0.5))
        (th, dth), (q, dq) = plant.rotor_state(), plant.joint_state()
        assert plant.joint_angles() == th
        assert max(abs(a - b) for a, b in zip(th, q, strict=True)) > 1e-7
        K, D = plant.opt.gear_stiffness, plant.gear_damping
        want = [K[i] * (th[i] - q[i]) + D[i] * (dth[i] - dq[i]) for i in range(3)]
        assert plant.gear_torque() == pytest.approx(want, rel=1e-12)
    finally:
        plant.close()
    rigid = PybulletArmPlant(robot, PybulletOptions(reference_pose=q0, mount_x=None, **QUIET))
    try:
        rigid.reset(q0)
        rigid.step((1.0, -1.0, 0.5))
        assert rigid.joint_angles() == rigid.joint_state()[0]
        assert rigid.gear_torque() == (0.0, 0.0, 0.0)
    finally:
        rigid.close()


def test_gear_damping_is_the_damping_ratio_of_each_joints_two_mass_mode():
    """D = 2 ζ √(K J_r J_l / (J_r + J_l)), worked by hand for one joint."""
    d = gear_damping((1.0e4, 2.0e4, 4.0e4), (1.0, 0.5, 0.25), (1.0, 0.5, 0.25), 0.05)
    assert d[0] == pytest.approx(2 * 0.05 * math.sqrt(1.0e4 * 0.5), rel=1e-12)
    assert d[1] == pytest.approx(2 * 0.05 * math.sqrt(2.0e4 * 0.25), rel=1e-12)
    assert d[2] == pytest.approx(2 * 0.05 * math.sqrt(4.0e4 * 0.125), rel=1e-12)


def test_modal_frequencies_of_decoupled_joints_are_the_two_mass_resonances():
    """A diagonal link mass matrix decouples the joints: three rigid modes (0 Hz) and
    the three two-mass resonances √(K (1/J_r + 1/J_l)) / 2π."""
    K, Jr, Jl = (1.0e4, 2.0e4, 3.0e4), (1.0, 2.0, 3.0), (0.5, 0.25, 0.125)
    f = modal_frequencies(Jr, np.diag(Jl), K)
    want = sorted(math.sqrt(k * (1 / r + 1 / j)) / (2 * math.pi) for k, r, j in zip(K, Jr, Jl, strict=True))
    assert f[:3] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert f[3:] == pytest.approx(want, rel=1e-9)
    assert substeps_for(270.0, 1e-3, 12) == 4 and substeps_for(10.0, 1e-3, 12) == 1


def _push_to_the_mount(plant: PybulletArmPlant, limits, cycles: int) -> tuple[np.ndarray, np.ndarray]:
    """Torques J_xᵀ F scaled onto the torque limits (the hardest +x push the drives can
    give at each pose); the load cell and the tip's x per cycle."""
    cell, x = np.empty(cycles), np.empty(cycles)
    for k in range(cycles):
        q = plant.joint_state()[0]
        _, J = plant.arm.fk_jacobian(q)
        jx = np.array(J[0])
        s = min(lim / abs(j) for lim, j in zip(limits, jx, strict=True) if abs(j) > 1e-9)
        plant.step(tuple(float(v) for v in s * jx))  # type: ignore[arg-type]
        cell[k] = plant.load_cell()
        x[k] = plant.arm.fk(plant.joint_state()[0])[0]
    return cell, x


def test_a_push_at_the_torque_limits_cannot_put_the_tip_through_the_mount(robot, q0):
    """The softest contact (1 kN/m, undamped) and the drives' full torque along +x for
    2 s: the tip sinks deep into the soft contact but never past the mount, and the cell
    reads compression whenever the tip is in it (a mount 10 cm deep and
    4 cm high, let a deep soft contact's normal turn: the cell then read -5.2 N)."""
    opts = PybulletOptions(
        reference_pose=q0, mount_x=0.48, contact_stiffness=1e3, contact_damping=0.0, **QUIET
    )
    plant = PybulletArmPlant(robot, opts)
    try:
        plant.reset(q0)
        for _ in range(5):
            plant.step((0.0, 0.0, 0.0))  # the mount goes in place
        cell, x = _push_to_the_mount(plant, robot.torque_limits, 2000)
    finally:
        plant.close()
    touching = x > 0.48 - opts.tip_radius + 1e-4
    assert touching.sum() > 500 and x.max() > 0.53  # deep into the soft contact
    assert np.all(cell[touching] > 0.0)  # compression whenever the tip is in the mount
    assert float(np.max(cell)) > 50.0


def test_the_load_cell_reads_in_steps_of_its_resolution(robot, q0):
    plant = PybulletArmPlant(
        robot,
        PybulletOptions(
            reference_pose=q0, mount_x=0.46, contact_stiffness=1e4, force_noise=0.01, force_resolution=0.02
        ),
    )
    try:
        plant.reset(q0)
        for _ in range(5):
            plant.step((0.0, 0.0, 0.0))
        _, _ = _push_to_the_mount(plant, (2.0, 2.0, 1.0), 300)
        readings = [plant.load_cell() for _ in range(50)]
    finally:
        plant.close()
    assert max(readings) > 0.5
    for r in readings:
        assert abs(r / 0.02 - round(r / 0.02)) < 1e-9


def test_the_profiles_say_what_they_are(robot, q0):
    """steel-mount: flexible, stiff and barely damped, the catalogue K1 stiffnesses,
    0.3 × J_n; soft: rigid joints and a damped 1 kN/m contact. An override wins over the profile; a name
    that is not a profile is refused, naming the ones there are."""
    hw = plant_options("steel-mount", reference_pose=q0)
    assert hw.joints == "flexible" and hw.gear_stiffness == (1.0e4, 1.0e4, 0.47e4)
    assert hw.contact_stiffness == pytest.approx(1 / (1e-6 + 1e-8)) and hw.contact_damping <= 5.0
    assert hw.inertia_scale == 0.3 and hw.force_resolution == 0.02
    soft = plant_options("soft")
    assert (soft.joints, soft.contact_stiffness, soft.contact_damping, soft.inertia_scale) == (
        "rigid",
        1e3,
        50.0,
        1.0,
    )
    assert plant_options("soft", contact_damping=5.0).contact_damping == 5.0
    with pytest.raises(ValueError, match="accepted: one of paper-fit, soft, steel-mount"):
        plant_options("steel")
    plant = PybulletArmPlant(robot, hw)
    try:
        # at least 12 physics steps per period of the highest resonance
        assert plant.substeps / (plant.frequencies[-1] * robot.sample_time) >= 12
    finally:
        plant.close()
    assert set(profile_names()) == {"paper-fit", "soft", "steel-mount"}
    cfg = PlantCfg(profile="soft", contact_stiffness=5e4, joints="flexible")
    o = cfg.options(reference_pose=q0)
    assert (o.joints, o.contact_stiffness, o.contact_damping) == ("flexible", 5e4, 50.0)
    assert "soft: flexible joints, contact 5e+04 N/m, c = 50 N s/m" in cfg.describe()
    assert cfg.describe(mount=False) == "soft: flexible joints, no mount, inertia 1 × J_n"


@pytest.mark.parametrize("fx", [2.0, 5.0])
def test_the_adaptive_force_loop_settles_on_a_stiff_undamped_contact_through_the_can_stack(
    robot, ctrl_cfg, q0, fx
):
    """50 kN/m with 2 N s/m (rigid joints, inertia 0.3 × J_n), the mount 1 cm in front of
    X0_ref, through frames, 20 s of force control: the proposed method with the adaptive
    K_f touches at most at the approach speed (2 mm/s: about 5 s after force on), never
    loses contact after the first touch, and holds F_x^ref within 5 % over the last second
    (10 s of force control were too few: the impact leaves 2.75 N, held by the rotors'
    stiction, and the IDOB works it off within seconds). With the constant K_f = 10 F_x^ref the same contact
    bounces (the regression this guards)."""
    cfg = load_bus()
    laws = {}
    for law in ("adaptive", "constant"):
        c = ctrl_cfg.with_force(law=law)
        opts = PybulletOptions(
            reference_pose=q0,
            inertia_scale=0.3,
            mount_x=0.46,
            mount_from=3.0,
            contact_stiffness=5e4,
            contact_damping=2.0,
        )
        with buses(2) as (mbus, ebus):
            plant = PybulletArmPlant(robot, opts)
            emu = emulator(ebus, cfg, plant)
            bring_up(mbus, emu, cfg)
            io = ArmIO(mbus, cfg)
            ctrl = make_controller("proposed", robot, c, "5N" if fx > 3 else "2N")
            run = run_over_bus(
                ctrl,
                io,
                standard_phases(q0, fx, 3.0, 20.0),
                plant.arm,
                robot.sample_time,
                q0,
                pump=emu.service,
            )
            plant.close()
        laws[law] = run.trace
    tr = laws["adaptive"]
    force = tr.mode == int(RefMode.FORCE)
    f = tr.force[force]
    touching = f > 0.05 * fx
    first = int(np.argmax(touching))
    assert touching.any() and first > 0
    assert np.all(touching[first:]), "contact lost after the first touch"
    last = tr.force_filtered[-1000:]
    assert abs(float(last.mean()) - fx) < 0.05 * fx
    assert float(last.std()) < 0.05 * fx
    fc = laws["constant"].force[laws["constant"].mode == int(RefMode.FORCE)]
    on = fc > 0.05 * fx
    assert int(np.sum(on[:-1] & ~on[1:])) >= 2  # the constant gain bounces


def test_the_cli_takes_a_profile_by_name_or_path_and_names_the_ones_there(tmp_path, capsys):
    from hpfc_hil.cli import build_parser  # noqa: PLC0415

    parser = build_parser()
    assert parser.parse_args(["sim", "--profile", "steel-mount"]).profile == "steel-mount"
    mine = tmp_path / "mine.yaml"
    mine.write_text("joints: rigid\ncontact_stiffness: 3.0e3\n")
    assert parser.parse_args(["sim", "--profile", str(mine)]).profile == str(mine)
    assert plant_options(str(mine)).contact_stiffness == 3e3
    with pytest.raises(SystemExit) as e:
        parser.parse_args(["sim", "--profile", "paper-hardware"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "'paper-hardware' is not a profile" in err and "paper-fit, soft, steel-mount" in err


def test_a_run_can_choose_the_proposed_methods_force_law(robot, ctrl_cfg):
    """``force_law`` in a scenario's run overrides controller.yaml's for that run only;
    ``config`` (the default) keeps it."""
    from drivers.bus_config import load_bus as _bus  # noqa: PLC0415
    from hpfc_hil.experiments.reproduce import configs_for  # noqa: PLC0415
    from hpfc_hil.experiments.scenario import RunCfg  # noqa: PLC0415

    for law, want in (("adaptive", "adaptive"), ("constant", "constant"), ("config", ctrl_cfg.force.law)):
        run = RunCfg(label="r", controller="proposed", fx=2.0, force_law=law)
        _, c, _ = configs_for(run, robot, ctrl_cfg, _bus())
        assert c.force.law == want
        assert c.force.max_contact_stiffness == ctrl_cfg.force.max_contact_stiffness
