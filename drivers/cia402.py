"""CiA 402 (drive profile) words and states, shared by the master and the emulated drive.

Statusword 0x6041 → :class:`State` by the masks of CiA 402 table "statusword", and the
controlword 0x6040 commands that walk the state machine to *operation enabled*.
"""

from __future__ import annotations

from enum import Enum

CONTROLWORD, STATUSWORD = 0x6040, 0x6041
MODES_OF_OPERATION, MODES_DISPLAY = 0x6060, 0x6061
POSITION_ACTUAL, TARGET_TORQUE, MAX_TORQUE = 0x6064, 0x6071, 0x6072
RATED_TORQUE, TORQUE_ACTUAL = 0x6076, 0x6077
ENCODER_RESOLUTION = 0x608F  #: sub 1 encoder increments, sub 2 motor revolutions
GEAR_RATIO = 0x6091  #: sub 1 motor revolutions, sub 2 shaft revolutions
SUPPORTED_MODES = 0x6502  #: supported drive modes, one bit per mode
MODE_BIT_CST = 1 << 9  #: 0x6502 bit 9: cyclic synchronous torque
ERROR_CODE = 0x603F  #: CiA 402 error code: the code of the last fault (CiA 301 EMCY codes)
DEVICE_TYPE, IDENTITY, PRODUCER_HEARTBEAT, CONSUMER_HEARTBEAT = 0x1000, 0x1018, 0x1017, 0x1016
MODE_CST = 10  #: cyclic synchronous torque

# controlword commands (bits 0 switch on, 1 enable voltage, 2 quick stop (active low),
# 3 enable operation, 7 fault reset)
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080

SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


#: (mask, value, state), checked in order
_DECODE = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

#: the state bits a device reports for each state
STATE_BITS = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23,
    State.OPERATION_ENABLED: 0x27,
    State.QUICK_STOP_ACTIVE: 0x07,
    State.FAULT_REACTION_ACTIVE: 0x0F,
    State.FAULT: 0x08,
}


def decode_statusword(sw: int) -> State | None:
    """The state a statusword reports, or None for a bit pattern CiA 402 does not define."""
    for mask, value, state in _DECODE:
        if sw & mask == value:
            return state
    return None


def next_command_to_enable(state: State) -> int | None:
    """Controlword that moves one step toward *operation enabled*; None when there, or in
    a state that needs something else first (fault: use a fault-reset edge)."""
    return {
        State.SWITCH_ON_DISABLED: CW_SHUTDOWN,
        State.READY_TO_SWITCH_ON: CW_SWITCH_ON,
        State.SWITCHED_ON: CW_ENABLE_OPERATION,
        State.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
    }.get(state)
