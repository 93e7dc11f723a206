"""``hpfc identify``: the excitation through the supervisor, the least squares, the refusals.

The closed-loop tests run the real emulator (PyBullet behind the emulated CiA 402 drives)
on python-can's virtual bus, in lockstep: every count is of cycles (simulated time), and
every wait is bounded by the run's own cycle budget (the settle timeout, the excitation's
length)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import pytest

from hpfc_hil.calibration.identify import ExcitationPlan, JointEstimate, JointFit, refusal
from hpfc_hil.cli import identify as identify_cli
from hpfc_hil.cli import main as cli_main
from hpfc_hil.errors import EXIT_ABORTED, EXIT_BUS_TAKEN, EXIT_OK, EXIT_REFUSED, EXIT_USAGE
from hpfc_hil.loop.supervisor import (
    EXCITE_MAX_SPEED,
    CycleInput,
    Excitation,
    Mode,
    Request,
    Supervisor,
)
from hpfc_hil.paper import q0_reference
from hpfc_hil.service.ownership import bus_id, take_bus_lock
from sim_bus.faults import DriveFault, FaultPlan

FRESH = (True, True, True, True)

#: two plants the identification is not told: (inertia scale, viscous, Coulomb per joint)
HIDDEN = [
    pytest.param(0.6, (0.5, 0.4, 0.2), (0.3, 0.25, 0.15), id="0.6xJn-friction-A"),
    pytest.param(1.5, (0.9, 0.15, 0.35), (0.6, 0.1, 0.4), id="1.5xJn-friction-B"),
    # paper-fit's values: joint 2's 2.7 N m of Coulomb friction holds it still while the
    # others are excited (a coupling column of zeros, which once made XᵀX singular)
    pytest.param(0.361384, (0.0923232, 0.0200723, 0.0450283), (0.270154, 2.70319, 0.105885), id="paper-fit"),
]


def _argv(scale, visc, coul, *more):
    return [
        "identify",
        "--sim",
        "--inertia-scale",
        str(scale),
        "--viscous",
        *map(str, visc),
        "--coulomb",
        *map(str, coul),
        *more,
    ]


@pytest.mark.slow
@pytest.mark.parametrize(("scale", "visc", "coul"), HIDDEN)
def test_identify_recovers_inertia_viscous_and_coulomb_friction_of_a_plant_it_is_not_told(
    scale, visc, coul, robot, capsys
):
    code = cli_main(_argv(scale, visc, coul, "--seconds", "3", "--json"))
    out = capsys.readouterr()
    assert code == EXIT_OK, out.err
    got = json.loads(out.out)
    assert [e["joint"] for e in got["joints"]] == [1, 2, 3]
    # the move to q0_ref, three excitations of 3 s and the settling after each: bounded
    assert 9000 < got["cycles"] < 9000 + 4 * 15_000
    for e in got["joints"]:
        i = e["joint"] - 1
        j_true = scale * robot.nominal_inertia[i]  # diag M(q0_ref) = inertia_scale x J_n
        assert e["inertia"] == pytest.approx(j_true, rel=0.10)
        assert e["viscous"] == pytest.approx(visc[i], rel=0.10)
        assert e["coulomb"] == pytest.approx(coul[i], rel=0.10)
        assert e["ratio"] == pytest.approx(scale, rel=0.10)
        assert e["j_n"] == robot.nominal_inertia[i]
        for k in ("inertia_se", "viscous_se", "coulomb_se"):
            # a standard error within 10 % of the value, or of 0.005 (paper-fit's 0.02 viscous)
            assert 0 < e[k] < 0.1 * max(abs(e[k.removesuffix("_se")]), 0.05)
        lo, hi = e["band"]
        assert 0.15 < lo < 0.25 and 8 < hi < 10
        assert e["inside"] is True and e["suggestion"] == ""


# --- refusals: nothing moves ----------------------------------------------------------------


@pytest.fixture(scope="module")
def cfgs():
    return identify_cli.load_configs(argparse.Namespace(config_dir=None, config=None))


def _session(cfgs, faults=None, start=None):
    opts = identify_cli.sim_options(
        cfgs, argparse.Namespace(sim_profile=None, inertia_scale=None, viscous=None, coulomb=None)
    )
    return identify_cli.sim_session(cfgs, opts, faults=faults, start=start)


def _recording(loop) -> list[tuple[int, int, int]]:
    """Every RPDO's per-mille torques from now on."""
    sent: list[tuple[int, int, int]] = []
    write = loop.io.write

    def record(tau):
        pm = write(tau)
        sent.append(pm)
        return pm

    loop.io.write = record
    return sent


def _one_error_line(err: str, *parts: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for p in parts:
        assert p in lines[0], lines[0]
    return lines[0]


PLAN = ExcitationPlan(seconds=2.0)


def test_identify_refuses_in_fault_and_sends_no_torque(cfgs, capsys):
    with _session(cfgs, faults=FaultPlan(drive_faults=(DriveFault(node_id=2, at_cycle=3),))) as loop:
        q_before = loop.plant.joint_state()[0]
        sent = _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl)
        sent = list(sent)  # (not the zero torque the session sends as it closes)
        assert loop.supervisor.mode == Mode.FAULT
        assert loop.plant.joint_state()[0] == pytest.approx(q_before, abs=1e-9)
    assert code == EXIT_REFUSED
    _one_error_line(capsys.readouterr().err, "refused", "in fault", "drive 2 in fault", "fault_reset")
    assert 0 < len(sent) <= 20 and all(pm == (0, 0, 0) for pm in sent)


def test_identify_refuses_when_a_stop_is_latched_and_steps_no_cycle(cfgs, capsys):
    with _session(cfgs) as loop:
        sup = loop.supervisor
        sup.submit(Request("stop"))
        loop.step()
        assert sup.mode == Mode.STOPPED and sup.stop_latched
        cycles, sent = loop.stats.cycles, _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl)
        sent = list(sent)
        assert (sup.mode, sup.stop_latched, sup.queued, loop.stats.cycles) == (Mode.STOPPED, True, 0, cycles)
    assert code == EXIT_REFUSED and sent == []
    _one_error_line(capsys.readouterr().err, "refused", "a stop is latched", "resume")


def test_identify_refuses_when_not_idle_and_leaves_the_supervisor_as_it_was(cfgs, capsys):
    with _session(cfgs) as loop:
        sup = loop.supervisor
        sup.submit(Request("position"))
        loop.step()
        assert sup.mode == Mode.POSITION
        refs, cycles, sent = sup.refs, loop.stats.cycles, _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl)
        sent = list(sent)
        assert (sup.mode, sup.refs, sup.queued, loop.stats.cycles) == (Mode.POSITION, refs, 0, cycles)
        assert not sup.exciting
    assert code == EXIT_REFUSED and sent == []
    _one_error_line(capsys.readouterr().err, "refused", "mode is position, not idle")


def test_identify_refuses_when_the_torque_limits_are_unset_and_sends_no_torque(cfgs, capsys):
    with _session(cfgs) as loop:
        sup = loop.supervisor
        sup.robot = dataclasses.replace(sup.robot, torque_limits=(0.0, 0.0, 0.0))
        q_before = loop.plant.joint_state()[0]
        sent = _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl)
        sent = list(sent)
        assert sup.mode == Mode.IDLE and sup.queued == 0
        assert loop.plant.joint_state()[0] == pytest.approx(q_before, abs=1e-9)
    assert code == EXIT_REFUSED
    _one_error_line(capsys.readouterr().err, "refused", "torque limits unset", "accepted: three values > 0")
    assert len(sent) == 20 and all(pm == (0, 0, 0) for pm in sent)


def test_a_stop_aborts_the_excitation_at_the_next_cycle_boundary(cfgs, capsys):
    stop_at: list[int] = []

    def stop_mid_excitation(loop) -> None:
        sup = loop.supervisor
        if sup.exciting and sup._excite_k == 500 and not stop_at:
            sup.submit(Request("stop"))
            stop_at.append(len(sent))

    with _session(cfgs, start=q0_reference(cfgs.robot, cfgs.ctrl.ik.elbow)) as loop:
        sent = _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl, on_cycle=stop_mid_excitation)
        sent = list(sent)
        sup = loop.supervisor
        assert sup.mode == Mode.STOPPED and not sup.exciting and sup.excitations == 0
    assert code == EXIT_ABORTED
    _one_error_line(capsys.readouterr().err, "aborted", "stopped")
    (k,) = stop_at
    assert any(pm != (0, 0, 0) for pm in sent[k - 50 : k])  # it was moving the arm
    assert len(sent) == k + 1 and sent[k] == (0, 0, 0)  # the next cycle: zero torque, and the end


def test_sigint_during_the_excitation_stops_within_two_cycles(cfgs, capsys):
    """Ctrl-C (SIGINT to this process) mid-sweep: the handler only sets a flag (it could
    interrupt the loop's thread inside the supervisor's lock); the runner submits the stop
    before the next cycle: zero torque within two cycles, exit 11."""
    import os  # noqa: PLC0415
    import signal  # noqa: PLC0415

    sent_at: list[int] = []

    def interrupt(loop) -> None:
        sup = loop.supervisor
        if sup.exciting and sup._excite_k == 500 and not sent_at:
            os.kill(os.getpid(), signal.SIGINT)
            sent_at.append(len(sent))

    with _session(cfgs, start=q0_reference(cfgs.robot, cfgs.ctrl.ik.elbow)) as loop:
        sent = _recording(loop)
        code = identify_cli.identify_on(loop, PLAN, cfgs.ctrl, on_cycle=interrupt)
        sent = list(sent)
        assert loop.supervisor.mode == Mode.STOPPED
    assert code == EXIT_ABORTED
    _one_error_line(capsys.readouterr().err, "aborted", "stopped")
    (k,) = sent_at
    assert len(sent) <= k + 2 and sent[-1] == (0, 0, 0)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back


# --- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "parts"),
    [
        (["--amplitude", "0.5"], ("--amplitude = 0.5", "accepted: (0, 0.3] rad")),
        (["--amplitude", "nan"], ("--amplitude = nan", "accepted")),
        (["--joints", "4"], ("--joints", "invalid choice: 4", "1, 2, 3")),
        (["--seconds", "0.5"], ("--seconds = 0.5", "accepted: [1, 120] s")),
        (["--band", "1", "5"], ("--band = 5", "accepted: (0, 3] Hz")),
    ],
)
def test_a_flag_out_of_range_is_a_usage_error_naming_the_accepted_range(argv, parts, capsys):
    with pytest.raises(SystemExit) as e:
        cli_main(["identify", "--sim", *argv])
    assert e.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    assert "Traceback" not in err
    line = err.strip().splitlines()[-1]
    for p in parts:
        assert p in line, line


@pytest.mark.parametrize(
    ("argv", "parts"),
    [
        (["--sim", "--band", "1.5", "0.5"], ("band = [1.5, 0.5] Hz", "0 < f_start < f_stop <= 3 Hz")),
        (["--sim", "--joints", "2", "2"], ("joints = [2, 2]", "each joint once")),
        (["--viscous", "1", "1", "1"], ("--viscous only with --sim",)),
        (["--sim", "--channel", "can0"], ("--interface/--channel are for a real bus",)),
    ],
)
def test_inconsistent_flags_are_one_line_and_the_usage_exit_code(argv, parts, capsys):
    assert cli_main(["identify", *argv]) == EXIT_USAGE
    _one_error_line(capsys.readouterr().err, *parts)


def test_a_bus_held_by_a_daemon_is_refused_before_any_frame(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("HPFC_LOCK_DIR", str(tmp_path))
    lock = take_bus_lock(bus_id("socketcan", "can-identify-test"))
    try:
        code = cli_main(["identify", "--interface", "socketcan", "--channel", "can-identify-test"])
    finally:
        lock.release()
    assert code == EXIT_BUS_TAKEN
    _one_error_line(capsys.readouterr().err, "has a master already", "nothing was sent")


# --- the supervisor's excite request (no bus) ----------------------------------------------------


@pytest.fixture
def held(robot, ctrl_cfg):
    """A supervisor holding q0_ref, settled."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    sup = Supervisor(robot, q0)
    assert sup.submit(Request("position")).ok
    for _ in range(sup.limits.settle_cycles + 1):
        sup.begin_cycle()
        sup.end_cycle(CycleInput(sup.refs.q, (0.0, 0.0, 0.0), 0.0, FRESH), (0.0, 0.0, 0.0))
    assert sup.settled
    return sup


def _cycle(sup, dq=(0.0, 0.0, 0.0)):
    refs = sup.begin_cycle()
    return refs, sup.end_cycle(CycleInput(refs.q, dq, 0.0, FRESH), (1.0, 1.0, 1.0))


def test_excite_offsets_one_joint_by_the_faded_chirp_and_ends_holding_q0_ref(held):
    sup = held
    q0 = sup.q0_ref
    assert sup.submit(Request("excite", (2, 0.2, 0.5, 1.0, 1.0))).ok
    ex = None
    for k in range(1000):
        refs, _ = _cycle(sup)
        ex = ex or sup.excitation
        assert refs.q[0] == q0[0] and refs.q[2] == q0[2]
        assert refs.q[1] - q0[1] == pytest.approx(ex.offset(k), abs=1e-15)
        assert abs(refs.q[1] - q0[1]) <= 0.2
        assert sup.mode == Mode.POSITION and sup.exciting
    assert ex.offset(0) == 0.0 and ex.cycles == 1000
    refs, _ = _cycle(sup)
    assert refs.q == q0 and not sup.exciting and sup.excitations == 1 and not sup.settled


def test_the_chirp_stays_within_its_amplitude_and_starts_and_ends_at_rest():
    ex = Excitation(1, 0.25, 0.2, 2.0, 5000, 0.001)
    r = [ex.offset(k) for k in range(5000)]
    assert max(abs(x) for x in r) <= 0.25 and max(abs(x) for x in r) > 0.24
    assert abs(r[1]) < 1e-6 and abs(r[-1]) < 1e-4
    assert ex.offset(-1) == ex.offset(5000) == 0.0


@pytest.mark.parametrize(
    ("values", "part"),
    [
        ((4, 0.1, 0.2, 1.0, 5.0), "joint = 4; accepted: 1, 2 or 3"),
        ((1, 0.31, 0.2, 1.0, 5.0), "amplitude = 0.31 rad; accepted: (0, 0.3] rad"),
        ((1, 0.1, 1.0, 0.5, 5.0), "band = [1, 0.5] Hz"),
        ((1, 0.1, 0.2, 4.0, 5.0), "f_stop <= 3 Hz"),
        ((1, 0.1, 0.2, 1.0, 500.0), "duration = 500 s; accepted: [1, 120] s"),
        ((1, 0.1, 0.2, 1.0), "4 values"),
        ((1, math.inf, 0.2, 1.0, 5.0), "amplitude = inf is not finite"),
        # within every bound alone, but a reference peaking at 5.65 rad/s would fault the sweep
        ((1, 0.3, 0.2, 3.0, 5.0), "2π × amplitude × f_stop = 5.65 rad/s; accepted: at most 2.4 rad/s"),
    ],
)
def test_excite_out_of_its_safe_range_is_refused_naming_it(held, values, part):
    v = held.submit(Request("excite", values))
    assert not v.ok and part in v.error
    assert held.queued == 0


def test_excite_is_refused_when_idle_stopped_in_fault_or_unsettled(robot, ctrl_cfg, held):
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    ok = (1, 0.1, 0.2, 1.0, 5.0)
    idle = Supervisor(robot, q0)
    assert "mode is idle" in idle.submit(Request("excite", ok)).error
    held.submit(Request("stop"))
    assert "stopped: send resume first" in held.submit(Request("excite", ok)).error
    fault = Supervisor(robot, q0)
    fault.begin_cycle()
    fault.end_cycle(CycleInput(q0, (0.0, 0.0, 0.0), math.nan, FRESH), (0.0, 0.0, 0.0))
    assert fault.mode == Mode.FAULT
    assert "in fault" in fault.submit(Request("excite", ok)).error
    moving = Supervisor(robot, q0)
    moving.submit(Request("position"))
    moving.begin_cycle()
    assert "not settled" in moving.submit(Request("excite", ok)).error


def test_excite_is_refused_when_the_torque_limits_are_unset(held):
    held.robot = dataclasses.replace(held.robot, torque_limits=(20.0, math.nan, 10.0))
    err = held.submit(Request("excite", (1, 0.1, 0.2, 1.0, 5.0))).error
    assert "torque limits unset" in err


def test_a_new_reference_or_a_stop_ends_an_excitation_at_its_boundary(held):
    sup = held
    assert sup.submit(Request("excite", (1, 0.1, 0.2, 1.0, 5.0))).ok
    _cycle(sup)
    assert sup.exciting
    assert "excitation is running" in sup.submit(Request("force_on", (2.0,))).error
    assert "excitation of joint 1 is running" in sup.submit(Request("excite", (2, 0.1, 0.2, 1.0, 5.0))).error
    assert sup.submit(Request("position")).ok
    refs, _ = _cycle(sup)
    assert not sup.exciting and refs.q == sup.q0_ref and sup.excitations == 0
    for _ in range(sup.limits.settle_cycles + 1):
        _cycle(sup)
    assert sup.submit(Request("excite", (1, 0.1, 0.2, 1.0, 5.0))).ok
    _cycle(sup)
    sup.submit(Request("stop"))
    _, tau = _cycle(sup)
    assert sup.mode == Mode.STOPPED and not sup.exciting and tau == (0.0, 0.0, 0.0)


def test_a_joint_faster_than_the_excitation_speed_limit_faults(held):
    sup = held
    assert sup.submit(Request("excite", (3, 0.1, 0.2, 1.0, 5.0))).ok
    _cycle(sup)
    _, tau = _cycle(sup, dq=(0.0, EXCITE_MAX_SPEED * 1.01, 0.0))
    assert sup.mode == Mode.FAULT and "speed" in sup.fault_kinds and not sup.exciting
    assert "joint 2 at" in sup.fault_reason and tau == (0.0, 0.0, 0.0)


def test_the_speed_limit_applies_only_while_exciting(held):
    _cycle(held, dq=(0.0, EXCITE_MAX_SPEED * 2, 0.0))
    assert held.mode == Mode.POSITION


# --- the verdict --------------------------------------------------------------------------------


def test_an_inertia_outside_the_tolerated_band_comes_with_a_suggestion():
    fit = JointFit(2, 0.25, 0.01, 0.4, 0.01, 0.25, 0.01, 1000, 0.01)
    e = JointEstimate(fit, j_n=1.6772, band=(0.19, 9.2))
    assert e.ratio == pytest.approx(0.149, abs=1e-3) and not e.inside
    assert "nominal_inertia[1] to 0.25" in e.suggestion
    assert JointEstimate(fit, j_n=0.5, band=(0.19, 9.2)).suggestion == ""


def test_refusal_is_empty_for_an_idle_supervisor_with_its_limits(robot, ctrl_cfg):
    class _Loop:
        supervisor = Supervisor(robot, q0_reference(robot, ctrl_cfg.ik.elbow))

    assert refusal(_Loop()) == ""  # type: ignore[arg-type]


def test_identifys_exit_codes_are_the_tables_rows_that_name_it():
    from hpfc_hil.cli.identify import EXIT_TEXT  # noqa: PLC0415
    from hpfc_hil.errors import exit_codes_of  # noqa: PLC0415

    assert tuple(c for c, _ in EXIT_TEXT) == exit_codes_of("identify")
