"""The checked shutdown (:func:`drivers.shutdown.disable_drives`) against the emulated
drives: every drive read back as disabled, a silent node reported as such after a
bounded number of SDO requests, a drive that refuses the controlword reported as still
enabled. Counts of frames on the bus, not times."""

from __future__ import annotations

import logging
import struct

import can
import pytest
from bus_helpers import brought_up, buses
from canopen.sdo.exceptions import SdoAbortedError

from drivers import cia402 as ds
from drivers.bring_up import Master
from drivers.bus_config import load_bus
from drivers.shutdown import disable_drives
from sim_bus.emulator import NMT_STOPPED
from sim_bus.faults import FaultPlan, NodeWindow, Window
from sim_bus.object_store import ABORT_STATE

DISABLE = struct.pack("<BHBH2x", 0x2B, 0x6040, 0, ds.CW_DISABLE_VOLTAGE)  # expedited, 2 bytes
READ_SW = struct.pack("<BHB4x", 0x40, 0x6041, 0)


@pytest.fixture
def cfg():
    return load_bus()


def sdo_frames(sniff: can.BusABC, node: int) -> list[bytes]:
    """Everything the master sent to ``node``'s SDO server (requests and aborts)."""
    out = []
    while (m := sniff.recv(0)) is not None:
        if m.arbitration_id == 0x600 + node:
            out.append(bytes(m.data))
    return out


def all_frames(sniff: can.BusABC) -> list[tuple[int, bytes]]:
    out = []
    while (m := sniff.recv(0)) is not None:
        out.append((m.arbitration_id, bytes(m.data)))
    return out


def test_every_drive_is_read_back_disabled_then_nmt_stop(robot, cfg, caplog):
    with brought_up(robot, cfg) as (master, emu, sniff), caplog.at_level(logging.INFO, "drivers.shutdown"):
        with emu.serving():
            states = disable_drives(master, cfg)  # enters the master's context by itself
        frames = all_frames(sniff)
    assert states == {n: ds.State.SWITCH_ON_DISABLED for n in (1, 2, 3)}
    assert [d.sm.state for d in emu.drives] == [ds.State.SWITCH_ON_DISABLED] * 3
    assert set(emu.nmt.values()) == {NMT_STOPPED}
    master_frames = [f for f in frames if f[0] < 0x080 or 0x600 <= f[0] < 0x680]
    assert master_frames == [
        *((0x600 + n, x) for n in (1, 2, 3) for x in (DISABLE, READ_SW)),
        (0x000, bytes([0x02, 0])),
    ]
    assert caplog.messages[-1] == (
        "drive states at shutdown: 1: switch on disabled, 2: switch on disabled, 3: switch on disabled"
    )


@pytest.mark.parametrize("retries", [1, 3])
def test_a_silent_node_is_reported_after_a_bounded_number_of_requests(robot, cfg, caplog, retries):
    plan = FaultPlan(silence=(NodeWindow(3, Window(1)),))  # node 3 silent from SYNC 1 on
    with brought_up(robot, cfg, plan) as (master, emu, sniff), caplog.at_level(logging.INFO):
        with emu.serving(), master:  # the caller's context: used as it is
            states = disable_drives(master, cfg, retries=retries)
        to3 = sdo_frames(sniff, 3)
    assert states == {1: ds.State.SWITCH_ON_DISABLED, 2: ds.State.SWITCH_ON_DISABLED, 3: None}
    assert [d.sm.state for d in emu.drives] == [
        ds.State.SWITCH_ON_DISABLED,
        ds.State.SWITCH_ON_DISABLED,
        ds.State.OPERATION_ENABLED,  # it heard nothing
    ]
    requests = [f for f in to3 if f[0] != 0x80]  # canopen aborts each timed-out transfer
    assert requests == [DISABLE, READ_SW] * retries
    assert len(to3) - len(requests) == 2 * retries
    assert set(emu.nmt.values()) == {NMT_STOPPED}  # NMT stop all the same
    assert caplog.records[-1].levelno == logging.WARNING
    assert caplog.messages[-1] == (
        "drive states at shutdown: 1: switch on disabled, 2: switch on disabled, "
        "3: NO ANSWER (last known: operation enabled)"
    )


def test_a_drive_that_refuses_the_controlword_is_reported_still_enabled(robot, cfg, caplog):
    with brought_up(robot, cfg) as (master, emu, sniff), caplog.at_level(logging.INFO):

        def refuse(_cw: int) -> None:
            raise SdoAbortedError(ABORT_STATE)

        emu.drives[1].store.on_write(ds.CONTROLWORD, 0, refuse)
        with emu.serving():
            states = disable_drives(master, cfg, retries=3)
        to2 = sdo_frames(sniff, 2)
    assert states[2] == ds.State.OPERATION_ENABLED
    assert states[1] == states[3] == ds.State.SWITCH_ON_DISABLED
    assert to2 == [DISABLE, READ_SW] * 3  # answered (an abort, then the statusword): no timeouts
    assert "2: operation enabled (NOT DISABLED)" in caplog.messages[-1]


def test_retries_must_allow_one_attempt(robot, cfg):
    with buses(1) as (mbus,), pytest.raises(ValueError, match="at least one attempt"):
        disable_drives(Master(mbus, cfg), cfg, retries=0)
