"""CiA 301 (the CANopen application layer) as the bus tools and bring-up name it: NMT
states as heartbeats report them, and SDO abort codes as text."""

from __future__ import annotations

from canopen.sdo.exceptions import SdoAbortedError

#: NMT states by the value a heartbeat (0x700 + node id) carries
NMT_STATE_NAMES: dict[int, str] = {
    0x00: "boot-up",
    0x04: "stopped",
    0x05: "operational",
    0x7F: "pre-operational",
}


def abort_text(code: int) -> str:
    """``SDO abort 0x06020000 (Object does not exist)``: the code and its CiA 301 meaning."""
    return f"SDO abort 0x{code:08X} ({SdoAbortedError.CODES.get(code, 'unknown abort code')})"
