"""Bus load from the frames actually sent: CRC, stuffing, the default layout's budget."""

from __future__ import annotations

import dataclasses

import pytest

from drivers.bus_config import load_bus
from drivers.bus_load import bus_load, crc15, frame_bits, stuff_count, worst_case_frame_bits
from drivers.pdo import encode_torques, layouts_for


def _bits_of(data: bytes) -> list[int]:
    return [(b >> (7 - i)) & 1 for b in data for i in range(8)]


def test_crc15_check_value():
    # the CRC-15/CAN catalogue check value: CRC of ASCII "123456789"
    assert crc15(_bits_of(b"123456789")) == 0x059E


@pytest.mark.parametrize(
    "bits, n",
    [
        ([0] * 4, 0),
        ([0] * 5, 1),
        ([0] * 10, 2),  # the stuff bit (1) starts a new run; five more 0s need another
        ([1] * 5 + [0] * 4, 2),  # the stuffed 0 plus four 0s make a run of five
        ([0, 1] * 20, 0),
    ],
)
def test_stuff_count(bits, n):
    assert stuff_count(bits) == n


def test_frame_bits_bounds():
    for dlc in range(9):
        fixed = 47 + 8 * dlc  # unstuffed length, IFS included
        for data in (bytes(dlc), b"\xff" * dlc, bytes(range(dlc))):
            assert fixed <= frame_bits(0x123, data) <= worst_case_frame_bits(dlc)
    assert worst_case_frame_bits(8) == 135 and worst_case_frame_bits(0) == 55


def test_bad_frame_is_refused():
    with pytest.raises(ValueError, match="11-bit id"):
        frame_bits(0x800, b"")


def _cycle_frames(cfg):
    lay = layouts_for(cfg)
    frames = [(cfg.sync_cob_id, b"")]
    frames += encode_torques(lay, (1440, -1440, 700))
    frames += [(p.cob_id, p.pack(0x1237, -123456, -500)) for p in lay.drive_tpdo]
    frames.append((lay.load_cell_tpdo.cob_id, lay.load_cell_tpdo.pack(20000, 17, 0)))
    return frames


def test_default_layout_fits_the_budget_and_per_drive_does_not():
    cfg = load_bus()
    shared = bus_load(_cycle_frames(cfg), 1e-3, cfg.bitrate)
    assert shared.frames == 6
    assert shared.worst_case_bits == 55 + 115 + 3 * 135 + 115  # SYNC, RPDO(6), 3 TPDO(8), cell(6)
    assert shared.worst_case_load <= 0.70
    per = bus_load(_cycle_frames(dataclasses.replace(cfg, rpdo_layout="per_drive")), 1e-3, cfg.bitrate)
    assert per.frames == 8 and per.worst_case_load > 0.75
