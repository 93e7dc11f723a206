"""``drivers.dbc``: the DBC of bus.yaml's cyclic traffic parses back with cantools, agrees
with the master's own codec, and decodes a recorded closed-loop run's candump log into the
run's own trace; ``hpfc bus dbc`` writes it."""

from __future__ import annotations

import argparse
import dataclasses
import struct

import can
import cantools
import numpy as np
import pytest

from drivers.bus_config import load_bus
from drivers.bus_open import IN_PROCESS_LOG_CHANNEL, produced_ids
from drivers.cia301 import NMT_STATE_NAMES
from drivers.dbc import CELL_STATUS_NAMES, dbc_text, write_dbc
from drivers.pdo import CELL_FROZEN, CELL_OVERLOAD, encode_torques, layouts_for
from hpfc_hil.cli import bus as bus_cli
from hpfc_hil.control import make_controller
from hpfc_hil.loop.lockstep import run_over_bus
from hpfc_hil.paper import q0_reference, standard_phases
from sim_bus.in_process import in_process_arm
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


def load(text: str) -> cantools.database.can.Database:
    return cantools.database.load_string(text, "dbc")


@pytest.fixture(scope="module")
def cfg():
    return load_bus()


@pytest.fixture(scope="module")
def db(cfg):
    return load(dbc_text(cfg))


def test_the_dbc_has_every_cyclic_frame_of_the_bus_with_unique_little_endian_signals(cfg, db):
    ids = {m.frame_id: m for m in db.messages}
    devices = [1, 2, 3, 10]
    want = {0x080, 0x200, 0x181, 0x182, 0x183, 0x18A, *(0x80 + n for n in devices)}
    want |= {0x700 + n for n in [*devices, 127]}
    assert set(ids) == want
    assert [ids[c].length for c in (0x080, 0x200, 0x181, 0x18A, 0x81, 0x701, 0x77F)] == [0, 6, 8, 6, 8, 1, 1]
    signals = [s for m in db.messages for s in m.signals]
    assert len({s.name for s in signals}) == len(signals)
    assert all(s.byte_order == "little_endian" for s in signals)
    assert {n.name for n in db.nodes} == {"master", "drive1", "drive2", "drive3", "load_cell"}
    assert ids[0x080].senders == ["master"] and ids[0x183].senders == ["drive3"]
    assert ids[0x18A].senders == ["load_cell"] and ids[0x77F].senders == ["master"]
    signed = {s.name: s.is_signed for s in signals}
    assert signed["drive1_statusword"] is False and signed["drive1_position_actual"] is True
    assert signed["drive2_torque_actual"] is True and signed["drive3_target_torque"] is True
    assert signed["load_cell_force"] is True and signed["load_cell_counter"] is False
    for i, d in enumerate(cfg.drives):
        tx = db.get_message_by_name(f"drive{i + 1}_TPDO1").get_signal_by_name(f"drive{i + 1}_position_actual")
        assert tx.unit == "rad" and tx.scale == pytest.approx(1.0 / d.counts_per_rad, rel=1e-12)
        rx = db.get_message_by_name("RPDO_target_torque").get_signal_by_name(f"drive{i + 1}_target_torque")
        assert rx.unit == "N.m" and rx.scale == pytest.approx(d.joint_torque_per_permille, rel=1e-12)
        assert rx.maximum == pytest.approx(d.max_joint_torque)
    force = db.get_message_by_name("load_cell_TPDO1").get_signal_by_name("load_cell_force")
    assert force.unit == "N" and force.scale == pytest.approx(cfg.load_cell.newton_per_count)
    hb = db.get_message_by_name("drive2_heartbeat").get_signal_by_name("drive2_nmt_state")
    assert {int(k): str(v) for k, v in hb.choices.items()} == NMT_STATE_NAMES
    assert NMT_STATE_NAMES == {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}


def test_the_dbc_decodes_what_the_codec_packs(cfg, db):
    lay = layouts_for(cfg)
    d = cfg.drives[1]
    frame = lay.drive_tpdo[1].pack(0x1237, -123456, -700)
    got = db.decode_message(0x182, frame)
    assert got["drive2_statusword"] == 0x1237
    assert got["drive2_position_actual"] == pytest.approx(-123456 / d.counts_per_rad, rel=1e-12)
    assert got["drive2_torque_actual"] == pytest.approx(-700 * d.joint_torque_per_permille, rel=1e-12)
    [(cob, data)] = encode_torques(lay, (1440, -1, -1440))
    got = db.decode_message(cob, data)
    scale = [x.joint_torque_per_permille for x in cfg.drives]
    assert [got[f"drive{i + 1}_target_torque"] for i in range(3)] == pytest.approx(
        [1440 * scale[0], -1 * scale[1], -1440 * scale[2]], rel=1e-12
    )
    for status, name in CELL_STATUS_NAMES.items():
        got = db.decode_message(0x18A, lay.load_cell_tpdo.pack(-25_000, 200, status))
        assert got["load_cell_force"] == pytest.approx(-2.5)
        assert got["load_cell_counter"] == 200 and str(got["load_cell_status"]) == name
    assert CELL_STATUS_NAMES[CELL_OVERLOAD | CELL_FROZEN] == "overload, not updated"
    vendor = bytes([0x11, 0x22, 0x33, 0x44, 0x55])
    got = db.decode_message(0x81, struct.pack("<HB", 0x8250, 0x01) + vendor)
    assert (got["drive1_emcy_error_code"], got["drive1_emcy_error_register"]) == (0x8250, 0x01)
    assert got["drive1_emcy_vendor"] == int.from_bytes(vendor, "little")
    assert str(db.decode_message(0x77F, b"\x05")["master_nmt_state"]) == "operational"


def test_the_per_drive_layout_gives_one_rpdo_per_drive(cfg):
    per = dataclasses.replace(cfg, rpdo_layout="per_drive")
    db = load(dbc_text(per))
    lay = layouts_for(per)
    frames = encode_torques(lay, (100, -200, 300))
    assert [c for c, _ in frames] == [0x201, 0x202, 0x203]
    for i, (cob, data) in enumerate(frames):
        msg = db.get_message_by_frame_id(cob)
        assert msg.name == f"drive{i + 1}_RPDO1" and msg.length == 2 and msg.senders == ["master"]
        got = db.decode_message(cob, data)
        assert got == {
            f"drive{i + 1}_target_torque": pytest.approx(
                (100, -200, 300)[i] * per.drives[i].joint_torque_per_permille
            )
        }
    assert all(m.frame_id != 0x200 for m in db.messages)


def test_a_recorded_closed_loop_run_decodes_into_its_own_trace(robot, ctrl_cfg, cfg, db, tmp_path):
    """The candump log of a lockstep run over the in-process bus, read with can.LogReader
    and decoded with the DBC: cycle by cycle, the joint positions the drives sent are the
    trace's q (within one encoder count), the torques the master sent are the trace's
    torques (within one per mille step), the load cell's force is the trace's force. The log
    has one channel name, T for the master's frames and R for the devices'."""
    q0 = q0_reference(robot, ctrl_cfg.ik.elbow)
    plant = RigidArmPlant(robot, PlantOptions(reference_pose=q0, wall_from=0.5))
    log = tmp_path / "run.log"
    with in_process_arm(cfg, plant, record=log) as arm:
        run = run_over_bus(
            make_controller("proposed", robot, ctrl_cfg),
            arm.io,
            standard_phases(q0, 2.0, 0.5, 0.5),
            plant.arm,
            robot.sample_time,
            q0,
            pump=arm.emulator.service,
        )
    trace = run.trace
    n = len(trace.t)
    frames = list(can.LogReader(str(log)))
    assert {f.channel for f in frames} == {IN_PROCESS_LOG_CHANNEL}
    master_ids, device_ids = produced_ids(cfg, "master"), produced_ids(cfg, "devices")
    assert all((not f.is_rx) if f.arbitration_id in master_ids else f.is_rx for f in frames)
    assert {f.arbitration_id for f in frames if f.is_rx} <= device_ids
    assert sum(not f.is_rx for f in frames) > n and sum(f.is_rx for f in frames) > 4 * n

    q = np.full((n, 3), np.nan)
    tau = np.full((n, 3), np.nan)
    force = np.full(n, np.nan)
    k = -1  # cycle index: the frames after the k-th SYNC
    for f in frames:
        if f.arbitration_id == cfg.sync_cob_id:
            k += 1
            continue
        if k < 0 or f.arbitration_id not in (0x181, 0x182, 0x183, 0x18A, 0x200):
            continue
        sig = db.decode_message(f.arbitration_id, bytes(f.data))
        if f.arbitration_id == 0x200:
            tau[k] = [sig[f"drive{j + 1}_target_torque"] for j in range(3)]
        elif f.arbitration_id == 0x18A:
            force[k] = sig["load_cell_force"]
        else:
            j = f.arbitration_id - 0x181
            q[k, j] = sig[f"drive{j + 1}_position_actual"]
    assert k + 1 == n  # one SYNC per cycle of the trace
    count = np.array([1.0 / d.counts_per_rad for d in cfg.drives])
    step = np.array([d.joint_torque_per_permille for d in cfg.drives])
    limit = np.array([d.max_joint_torque for d in cfg.drives])
    assert np.all(np.abs(q - trace.q) <= count)  # NaN (a TPDO missing) fails too
    assert np.all(np.abs(tau - np.clip(trace.tau, -limit, limit)) <= step)
    assert np.allclose(tau, run.permille * step, rtol=1e-12, atol=0.0)
    assert np.all(np.abs(force - trace.force) <= cfg.load_cell.newton_per_count)
    assert np.ptp(trace.q, axis=0).min() > 100 * count.max()  # the arm moved: not a trivial match
    assert np.abs(trace.tau).max() > 10 * step.max()


# --- hpfc bus dbc -------------------------------------------------------------------------


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="hpfc")
    bus_cli.add_bus_parser(p.add_subparsers(dest="command", required=True))
    return p.parse_args(argv)


def test_hpfc_bus_dbc_writes_the_file_and_stdout_alike(cfg, tmp_path, capsys):
    out = tmp_path / "hpfc.dbc"
    assert bus_cli.run_bus(parse(["bus", "dbc", "-o", str(out)]), None) == bus_cli.EXIT_OK
    assert bus_cli.run_bus(parse(["bus", "dbc"]), None) == bus_cli.EXIT_OK
    text = capsys.readouterr().out
    assert out.read_bytes() == text.encode()  # as cantools writes a DBC: CRLF line ends
    db = load(text)
    assert db.get_message_by_name("SYNC").cycle_time == 1  # robot.yaml: T_s = 1 ms
    assert db.get_message_by_name("drive1_heartbeat").cycle_time == cfg.heartbeat_period_ms
    assert write_dbc(cfg, tmp_path / "lib.dbc").read_bytes() == dbc_text(cfg).encode()


def test_hpfc_bus_dbc_to_a_file_it_cannot_write_is_one_line_and_exit_3(tmp_path, capsys):
    (tmp_path / "a-file").write_text("")  # a missing directory is made; a file in its place is not
    target = tmp_path / "a-file" / "hpfc.dbc"
    assert bus_cli.run_bus(parse(["bus", "dbc", "-o", str(target)]), None) == bus_cli.EXIT_CONFIG
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hpfc bus dbc: cannot write {target}: ") and "\n" not in err


def test_bus_yaml_eds_and_dbc_agree_on_every_mapped_object(cfg, db):
    """One source of truth: each object the PDO layouts (from bus.yaml) map is in the node's
    EDS with that bit length and signedness, and the DBC has a signal at its bit offset in
    that frame with the same length and signedness."""
    import canopen.objectdictionary as cod  # noqa: PLC0415

    from drivers.bus_config import load_eds  # noqa: PLC0415

    signed_types = {cod.INTEGER8, cod.INTEGER16, cod.INTEGER32}
    lay = layouts_for(cfg)
    frames = [(d.node_id, lay.drive_tpdo[i]) for i, d in enumerate(cfg.drives)]
    frames.append((cfg.load_cell.node_id, lay.load_cell_tpdo))
    frames += [(d.node_id, lay.shared_frame) for d in cfg.drives[:1]] if lay.shared else []
    checked = 0
    for node, layout in frames:
        od = load_eds(cfg.eds_for(node), node)
        message = db.get_message_by_frame_id(layout.cob_id)
        by_start = {s.start: s for s in message.signals}
        offset = 0
        for obj in layout.objects:
            if not obj.is_dummy:
                var = od.get_variable(obj.index, obj.subindex)
                assert var is not None, f"node {node}: 0x{obj.index:04X} not in its EDS"
                assert len(var) == obj.bits and (var.data_type in signed_types) == obj.signed, obj
                sig = by_start[offset]
                assert (sig.length, sig.is_signed) == (obj.bits, obj.signed), (hex(layout.cob_id), sig.name)
                checked += 1
            offset += obj.bits
    assert checked == 3 * 3 + 3 + 3  # three TPDO objects per drive, three of the cell, three torques
