"""``drivers.bus_scan`` and ``hpfc bus scan``: the nodes that answer, their identity and
NMT state, in bounded time, reading only; a silent bus costs one request per node id."""

from __future__ import annotations

import argparse
import json
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest
from bus_helpers import bring_up, buses, channel, emulator

from drivers.bus_config import load_bus
from drivers.bus_scan import NO_HEARTBEAT, BusScanner, NodeRecord, format_scan, scan_as_json, scan_bus
from hpfc_hil.cli import bus as bus_cli
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant

#: node ids of the emulated arm: three drives and the load cell (bus.yaml)
ARM_NODES = (1, 2, 3, 10)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def u32(store, index: int, sub: int) -> int:
    """A value of an emulated device's object dictionary, as its SDO server serves it."""
    return int.from_bytes(store.get_data(index, sub), "little")


def expected_record(dev) -> dict[str, int]:
    s = dev.store
    return {
        "node_id": s.node_id,
        "device_type": u32(s, 0x1000, 0),
        "vendor_id": u32(s, 0x1018, 1),
        "product_code": u32(s, 0x1018, 2),
        "revision": u32(s, 0x1018, 3),
        "serial": u32(s, 0x1018, 4),
    }


def master_requests(frames: list[can.Message]) -> list[tuple[int, int, int, int]]:
    """(node, command specifier, index, sub) of each SDO request among ``frames``."""
    out = []
    for m in frames:
        if 0x600 < m.arbitration_id <= 0x67F:
            cs, index, sub = struct.unpack_from("<BHB", bytes(m.data))
            out.append((m.arbitration_id - 0x600, cs, index, sub))
    return out


@pytest.fixture
def plant(robot):
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def test_a_scan_of_the_emulated_arm_finds_its_four_nodes_with_their_identities_and_changes_nothing(plant):
    cfg = load_bus()
    ch = channel()
    ebus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        emu = emulator(ebus, cfg, plant)
        emu.power_on()  # boot-up frames before the scanner joins: it sees no heartbeat
        nmt_before = dict(emu.nmt)
        mbus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        sniff = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        try:
            with emu.serving():
                scanner = BusScanner(mbus, timeout=20.0, reply_timeout=3.0)
                nodes = scanner.run()
            frames = drain(sniff)
        finally:
            mbus.shutdown()
            sniff.shutdown()
    finally:
        ebus.shutdown()
    assert [n.node_id for n in nodes] == list(ARM_NODES)
    want = [expected_record(d) for d in (*emu.drives, emu.load_cell)]
    got = [
        {
            k: getattr(n, k)
            for k in ("node_id", "device_type", "vendor_id", "product_code", "revision", "serial")
        }
        for n in nodes
    ]
    assert got == want
    assert all(n.answered_sdo and n.problems == () for n in nodes)
    assert [n.profile for n in nodes] == [402, 402, 402, 404]
    assert all(n.nmt_state is None and n.nmt_state_name == NO_HEARTBEAT for n in nodes)
    # the master's side of the exchange: one read of 0x1000 per node id, then 0x1018:1-4
    # of each node found; uploads only (cs 0x40), no NMT
    reqs = master_requests(frames)
    assert sorted(r for r in reqs if r[2] == 0x1000) == [(n, 0x40, 0x1000, 0) for n in range(1, 128)]
    for n in ARM_NODES:
        assert [r for r in reqs if r[0] == n and r[2] == 0x1018] == [
            (n, 0x40, 0x1018, s) for s in (1, 2, 3, 4)
        ]
    assert len(reqs) == scanner.requests_sent == 127 + 4 * len(ARM_NODES)
    assert not [m for m in frames if m.arbitration_id == 0x000]
    assert emu.nmt == nmt_before


@contextmanager
def sync_producer(ch: str) -> Iterator[list[int]]:
    """A node that sends SYNC about every millisecond until the block ends (what the
    controller would do); yields [number sent]."""
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    stop = threading.Event()
    sent = [0]

    def run() -> None:
        msg = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
        while not stop.is_set():
            bus.send(msg)
            sent[0] += 1
            time.sleep(0.001)

    th = threading.Thread(target=run, name="sync-producer", daemon=True)
    th.start()
    try:
        yield sent
    finally:
        stop.set()
        th.join(5)
        bus.shutdown()


def test_heartbeats_seen_while_scanning_give_the_nmt_state_of_each_node(plant):
    """After bring-up (heartbeat 100 ms, NMT operational) with SYNCs running: the scan
    reads each node's state from the heartbeats on the bus, among 1 kHz TPDO traffic."""
    cfg = load_bus()
    ch = channel()
    mbus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    ebus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        emu = emulator(ebus, cfg, plant)
        bring_up(mbus, emu, cfg)
        with emu.serving(), sync_producer(ch) as syncs:
            # two heartbeat periods (in SYNCs) handled before the scan starts, so that the
            # verdict does not hang on the machine's speed; heartbeats go on during it
            deadline = time.monotonic() + 60.0
            while emu.stats.syncs < 200 and time.monotonic() < deadline:
                time.sleep(0.01)
            nodes = scan_bus(mbus, timeout=20.0, reply_timeout=3.0)
            n_sync = syncs[0]
    finally:
        mbus.shutdown()
        ebus.shutdown()
    assert n_sync >= 200 and emu.stats.syncs >= 200
    assert [n.node_id for n in nodes] == list(ARM_NODES)
    assert [(n.nmt_state, n.nmt_state_name) for n in nodes] == [(5, "operational")] * 4
    assert all(n.vendor_id is not None and n.serial is not None for n in nodes)


def test_a_silent_bus_gives_no_node_after_one_request_per_node_id_within_the_bound():
    with buses(2) as (mbus, sniff):
        t0 = time.monotonic()
        scanner = BusScanner(mbus, timeout=0.6)
        nodes = scanner.run()
        elapsed = time.monotonic() - t0
        frames = drain(sniff)
    assert nodes == []
    assert master_requests(frames) == [(n, 0x40, 0x1000, 0) for n in range(1, 128)]
    assert len(frames) == scanner.requests_sent == 127  # no retry, nothing else
    assert not scanner.hit_bound  # ended when its requests expired
    assert elapsed < 0.6 + 10.0  # the bound, with a margin for a loaded machine
    assert format_scan(nodes) == "no node answered"


def test_a_scan_among_continuous_traffic_ends_when_its_requests_expire_not_at_the_bound():
    """Frames that keep coming (a babbling node, 1 kHz PDOs) do not hold the scan open."""
    with buses(2) as (mbus, peer):
        stop = threading.Event()

        def babble() -> None:
            msg = can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False)
            while not stop.is_set():
                for _ in range(20):
                    peer.send(msg)
                time.sleep(0.001)

        th = threading.Thread(target=babble, daemon=True)
        th.start()
        try:
            scanner = BusScanner(mbus, timeout=30.0, reply_timeout=0.5)
            nodes = scanner.run()
        finally:
            stop.set()
            th.join(5)
    assert nodes == [] and scanner.requests_sent == 127
    assert not scanner.hit_bound


def test_a_node_heard_only_by_its_heartbeat_is_listed_without_identity():
    """A stopped node answers no SDO (CiA 301) but sends heartbeats; one in pre-operational
    that does not answer is listed with the problem."""
    with buses(2) as (mbus, peer):
        peer.send(can.Message(arbitration_id=0x705, data=b"\x04", is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x706, data=b"\x7f", is_extended_id=False))
        nodes = scan_bus(mbus, timeout=0.6)
    assert nodes == [
        NodeRecord(5, answered_sdo=False, nmt_state=4),
        NodeRecord(
            6, answered_sdo=False, nmt_state=0x7F, problems=("sends heartbeats but did not answer SDO",)
        ),
    ]
    assert [n.nmt_state_name for n in nodes] == ["stopped", "pre-operational"]
    table = format_scan(nodes)
    assert "stopped (no SDO answer)" in table and "node 6: sends heartbeats but did not answer SDO" in table


@contextmanager
def scripted_node(bus: can.BusABC, node: int, answers: dict[tuple[int, int], bytes | None]) -> Iterator[None]:
    """A node whose SDO server answers each upload request from ``answers`` (index, sub) ->
    the reply's 8 bytes, or None for no reply."""
    stop = threading.Event()

    def run() -> None:
        while not stop.is_set():
            msg = bus.recv(0.05)
            if msg is None or msg.arbitration_id != 0x600 + node:
                continue
            _, index, sub = struct.unpack_from("<BHB", bytes(msg.data))
            reply = answers.get((index, sub))
            if reply is not None:
                bus.send(can.Message(arbitration_id=0x580 + node, data=reply, is_extended_id=False))

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join(5)


def upload_reply(index: int, sub: int, value: int) -> bytes:
    return struct.pack("<BHBI", 0x43, index, sub, value)


def abort_reply(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


def test_an_abort_and_a_missing_answer_are_named_and_the_other_values_read():
    answers = {
        (0x1000, 0): upload_reply(0x1000, 0, 0x00020192),
        (0x1018, 1): upload_reply(0x1018, 1, 0x4D2),
        (0x1018, 2): abort_reply(0x1018, 2, 0x06090011),
        (0x1018, 3): None,
        (0x1018, 4): upload_reply(0x1018, 4, 77),
    }
    with buses(2) as (mbus, dev), scripted_node(dev, 7, answers):
        nodes = scan_bus(mbus, timeout=20.0, reply_timeout=2.0)
    assert len(nodes) == 1
    n = nodes[0]
    assert (n.node_id, n.device_type, n.vendor_id, n.product_code, n.revision, n.serial) == (
        7,
        0x00020192,
        0x4D2,
        None,
        None,
        77,
    )
    assert n.problems == (
        "object 0x1018:02: SDO abort 0x06090011 (Subindex does not exist)",
        "object 0x1018:03: no answer within 2 s",
    )
    assert json.loads(json.dumps(scan_as_json(nodes)))[0]["problems"] == list(n.problems)


def test_a_segmented_answer_is_named_and_the_transfer_aborted():
    """A node that answers 0x1018:04 with a segmented upload initiate (cs 0x41, size 4):
    the scan names it and sends that node an SDO abort for 0x1018:04, its only non-upload
    frame."""
    answers = {
        (0x1000, 0): upload_reply(0x1000, 0, 0x00020192),
        (0x1018, 1): upload_reply(0x1018, 1, 0x4D2),
        (0x1018, 2): upload_reply(0x1018, 2, 1),
        (0x1018, 3): upload_reply(0x1018, 3, 2),
        (0x1018, 4): struct.pack("<BHBI", 0x41, 0x1018, 4, 4),
    }
    with buses(3) as (mbus, dev, sniff), scripted_node(dev, 7, answers):
        nodes = scan_bus(mbus, timeout=20.0, reply_timeout=2.0, node_ids=[7])
        frames = drain(sniff)
    assert nodes[0].problems == (
        "object 0x1018:04: answered with a segmented upload (expected an expedited UNSIGNED32)",
    )
    to_node = [bytes(m.data) for m in frames if m.arbitration_id == 0x607]
    assert [d for d in to_node if d[0] != 0x40] == [struct.pack("<BHBI", 0x80, 0x1018, 4, 0x05040001)]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timeout": 0.0}, r"timeout = 0.0 s; accepted: 0 < timeout <= 3600"),
        (
            {"timeout": 1.0, "reply_timeout": 2.0},
            r"reply_timeout = 2.0 s; accepted: 0 < reply_timeout <= timeout",
        ),
        ({"node_ids": [0, 5, 128]}, r"node ids \[0, 128\]; accepted: 1-127"),
    ],
)
def test_bad_scan_arguments_name_the_value_and_the_range(kwargs, match):
    with buses(1) as (bus,), pytest.raises(ValueError, match=match):
        BusScanner(bus, **kwargs)


# --- hpfc bus scan ------------------------------------------------------------------------


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="hpfc")
    sub = p.add_subparsers(dest="command", required=True)
    bus_cli.add_bus_parser(sub)
    return p.parse_args(argv)


def test_the_exit_codes_are_those_of_hpfc():
    from hpfc_hil.errors import ExitCode, exit_codes_of  # noqa: PLC0415

    codes = (bus_cli.EXIT_OK, bus_cli.EXIT_USAGE, bus_cli.EXIT_CONFIG, bus_cli.EXIT_BUS)
    assert codes == (ExitCode.OK, ExitCode.USAGE, ExitCode.CONFIG, ExitCode.BUS)
    assert set(codes) <= set(exit_codes_of("bus scan"))


def test_hpfc_bus_scan_prints_the_nodes_of_the_emulated_arm(plant, capsys):
    cfg = load_bus()
    ch = channel()
    ebus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        emu = emulator(ebus, cfg, plant)
        emu.power_on()
        with emu.serving():
            code = bus_cli.run_bus(
                parse(["bus", "scan", "--interface", "virtual", "--channel", ch, "--timeout", "9", "--json"]),
                None,
            )
    finally:
        ebus.shutdown()
    out = capsys.readouterr()
    assert code == bus_cli.EXIT_OK, out.err
    got = json.loads(out.out)["nodes"]
    assert [(n["node_id"], n["profile"], n["serial"]) for n in got] == [
        (d.store.node_id, u32(d.store, 0x1000, 0) & 0xFFFF, u32(d.store, 0x1018, 4))
        for d in (*emu.drives, emu.load_cell)
    ]


def test_hpfc_bus_scan_of_a_silent_bus_says_so_and_exits_5(capsys):
    code = bus_cli.run_bus(
        parse(["bus", "scan", "--interface", "virtual", "--channel", channel(), "--timeout", "0.3"]), None
    )
    out = capsys.readouterr()
    assert code == bus_cli.EXIT_BUS == 5
    assert out.out.strip() == "no node answered"
    assert out.err.strip().splitlines() == [out.err.strip()]  # one line
    assert "no node answered within 0.3 s: nothing answers on the virtual bus" in out.err


def test_hpfc_bus_scan_of_an_interface_that_is_not_there_is_one_line_and_exit_5(capsys):
    code = bus_cli.run_bus(parse(["bus", "scan", "--interface", "socketcan", "--channel", "nosuch0"]), None)
    err = capsys.readouterr().err.strip()
    assert code == bus_cli.EXIT_BUS
    assert err.startswith("hpfc bus scan: cannot open the bus (socketcan nosuch0): ")
    assert "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "61", "soon"])
def test_a_bad_scan_timeout_is_a_usage_error_naming_the_range(value, capsys):
    with pytest.raises(SystemExit) as e:
        parse(["bus", "scan", "--timeout", value])
    assert e.value.code == 2
    assert f"--timeout = {value!r}" in capsys.readouterr().err
