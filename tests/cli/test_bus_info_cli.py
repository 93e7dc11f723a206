"""``hpfc bus info NODE``: every object of the node's EDS read back over SDO from the
emulated device built from that same EDS, and the errors a user meets."""

from __future__ import annotations

import json

import can
import pytest
from bus_helpers import channel, emulator

from drivers.bus_config import load_bus
from hpfc_hil.cli import build_parser, main
from hpfc_hil.cli import bus as bus_cli
from sim_bus.rigid_arm import PlantOptions, RigidArmPlant


@pytest.fixture
def plant(robot):
    return RigidArmPlant(robot, PlantOptions(wall_x=None))


def _info(argv: list[str], capsys, plant) -> tuple[int, str, str, object, list[can.Message]]:
    """``hpfc bus info ARGV`` against the emulator, and every frame on the bus meanwhile."""
    cfg = load_bus()
    ch = channel()
    ebus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    sniff = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    try:
        emu = emulator(ebus, cfg, plant)
        emu.power_on()
        with emu.serving():
            code = main(["bus", "info", *argv, "--interface", "virtual", "--channel", ch, "--timeout", "5"])
        frames = []
        while (m := sniff.recv(0)) is not None:
            frames.append(m)
    finally:
        ebus.shutdown()
        sniff.shutdown()
    out = capsys.readouterr()
    return code, out.out, out.err, emu, frames


def test_bus_info_only_reads(plant, capsys):
    """Every frame to the node is an SDO upload request: initiate (cs 0x40) or, for the
    device name, segment (cs 0x60/0x70); never a download (0x00-0x3F); no NMT."""
    code, _, err, _, frames = _info(["2"], capsys, plant)
    assert code == bus_cli.EXIT_OK, err
    to_node = [bytes(m.data) for m in frames if m.arbitration_id == 0x602]
    assert len(to_node) >= 40 and all(d[0] & 0xE0 in (0x40, 0x60) for d in to_node)
    assert any(d[0] & 0xE0 == 0x60 for d in to_node)  # the segmented read of 0x1008 was there
    assert not [m for m in frames if m.arbitration_id == 0x000]  # no NMT command
    masters = {m.arbitration_id for m in frames if 0x600 < m.arbitration_id <= 0x67F}
    assert masters == {0x602}  # and nothing to any other node


def test_bus_info_reads_back_the_eds_values_of_the_device(plant, capsys):
    code, out, err, emu, _ = _info(["3", "--json"], capsys, plant)
    assert code == bus_cli.EXIT_OK, err
    rows = {(r["index"], r["subindex"]): r for r in json.loads(out)}
    store = emu.drives[2].store
    for key in ((0x6076, 0), (0x6502, 0), (0x608F, 1), (0x6091, 1), (0x1018, 1), (0x1018, 2), (0x1018, 4)):
        want = int.from_bytes(store.get_data(*key), "little")
        assert rows[key]["value"] == want and rows[key]["error"] is None, key
    assert rows[0x6076, 0]["value"] == load_bus().drives[2].motor_rated_torque_mnm == 88
    assert rows[0x6502, 0]["value"] & (1 << 9)  # CST
    assert all(r["error"] is None for r in rows.values())


def test_bus_info_of_a_node_not_in_bus_yaml_names_the_accepted_ids(capsys):
    code = main(["bus", "info", "7", "--interface", "virtual", "--channel", channel()])
    err = capsys.readouterr().err
    assert code == bus_cli.EXIT_USAGE
    assert "NODE = 7 is not in bus.yaml; accepted: 1, 2, 3, 10" in err


def test_bus_info_of_a_silent_node_is_exit_5_without_a_traceback(capsys):
    code = main(["bus", "info", "2", "--interface", "virtual", "--channel", channel(), "--timeout", "0.05"])
    err = capsys.readouterr().err
    assert code == bus_cli.EXIT_BUS
    assert "node 2 did not answer" in err and "Traceback" not in err


@pytest.mark.parametrize("bad", ["0", "128", "x"])
def test_a_bad_node_id_is_a_usage_error(bad, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["bus", "info", bad])
    assert e.value.code == 2
    assert "accepted: 1-127" in capsys.readouterr().err


def test_global_flags_after_a_sub_verb(tmp_path):
    args = build_parser().parse_args(["bus", "scan", "--config-dir", str(tmp_path), "-v"])
    assert args.config_dir == tmp_path and args.verbose
    args = build_parser().parse_args(["config", "schema", "--config-dir", str(tmp_path)])
    assert args.config_dir == tmp_path
