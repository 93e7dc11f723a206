"""The emulator in another process, over python-can's udp_multicast bus inside a private
network namespace (lo alone). CI runs the whole suite in such a namespace (.ci/run);
elsewhere these tests skip and say why."""

from __future__ import annotations

import signal

import pytest
from bus_helpers import assert_reached_x0_then_held

from drivers import bus_open
from drivers.arm_io import ArmIO
from drivers.bring_up import Master
from drivers.bus_config import load_bus
from drivers.bus_open import UnsafeNetworkError, only_loopback, open_bus
from hpfc_base.kinematics import PlanarArm3
from hpfc_hil.control import make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases

in_private_netns = pytest.mark.skipif(
    not only_loopback()[0],
    reason=f"needs a private network namespace with lo alone (this one has {only_loopback()[1]}); "
    "`.ci/run` runs the suite inside `unshare -n`",
)


def test_udp_multicast_is_refused_outside_a_private_namespace(monkeypatch):
    monkeypatch.setattr(bus_open, "only_loopback", lambda: (False, ["eth0", "lo"]))
    with pytest.raises(
        UnsafeNetworkError, match="private network namespace with lo alone; this one has eth0, lo"
    ):
        open_bus(load_bus(), "master", interface="udp_multicast")


@in_private_netns
def test_closed_loop_with_the_emulator_in_another_process(robot, soft_cfg, procs):
    cfg = load_bus()
    q0 = q0_reference(robot, soft_cfg.ik.elbow)
    # soft: force control settled within the 10 s (see test_end_to_end._start_sim)
    emu = procs.hpfc("sim", "--interface", "udp_multicast", "--profile", "soft", "--mount-from", "3.0")
    assert emu.wait_for_line("emulator ready", 60), emu.log()
    bus = open_bus(cfg, "master", interface="udp_multicast")
    try:
        with Master(bus, cfg) as m:
            m.bring_up()
        io = ArmIO(bus, cfg)
        ctrl = make_controller("proposed", robot, soft_cfg)  # 10 mm/s against the soft contact
        arm = PlanarArm3.from_lengths(robot.links.lengths)
        run = run_over_bus(
            # force control 10 s: the adaptive K_f touches the mount 2.5 cm away after 2.7 s
            ctrl,
            io,
            standard_phases(q0, 2.0, 3.0, 10.0),
            arm,
            robot.sample_time,
            q0,
            read_timeout=2.0,
        )
    finally:
        bus.shutdown()
    emu.signal(signal.SIGTERM)
    rc = emu.wait(20)
    assert rc == 0, emu.log()
    assert any("emulator stopped after 13000 SYNCs" in line for line in emu.err_lines), emu.log()
    tr = run.trace
    assert run.readings_incomplete == 0 and io.counters.unknown == 0
    assert_reached_x0_then_held(tr, 2.0, force_tol=0.02)
