"""The device side of the CiA 402 state machine, as an emulated drive runs it.

Pure logic: :meth:`Ds402Device.on_controlword` applies a controlword, :meth:`fault`
enters *fault reaction active* (then *fault* on the next cycle), a fault reset is a
rising edge of controlword bit 7 and only leaves *fault* when the cause is gone.
"""

from __future__ import annotations

from drivers.cia402 import STATE_BITS, SW_REMOTE, SW_WARNING, State


def _command(cw: int) -> str | None:
    if cw & 0x87 == 0x06:
        return "shutdown"
    if cw & 0x8F == 0x07:
        return "switch_on"  # also "disable operation" from operation enabled
    if cw & 0x8F == 0x0F:
        return "enable_operation"
    if cw & 0x82 == 0x00:
        return "disable_voltage"
    if cw & 0x86 == 0x02:
        return "quick_stop"
    return None


_TRANSITIONS: dict[tuple[State, str], State] = {
    (State.SWITCH_ON_DISABLED, "shutdown"): State.READY_TO_SWITCH_ON,
    (State.READY_TO_SWITCH_ON, "switch_on"): State.SWITCHED_ON,
    (State.READY_TO_SWITCH_ON, "enable_operation"): State.OPERATION_ENABLED,  # CiA 402: 3 + 4
    (State.READY_TO_SWITCH_ON, "disable_voltage"): State.SWITCH_ON_DISABLED,
    (State.READY_TO_SWITCH_ON, "quick_stop"): State.SWITCH_ON_DISABLED,
    (State.SWITCHED_ON, "enable_operation"): State.OPERATION_ENABLED,
    (State.SWITCHED_ON, "shutdown"): State.READY_TO_SWITCH_ON,
    (State.SWITCHED_ON, "disable_voltage"): State.SWITCH_ON_DISABLED,
    (State.SWITCHED_ON, "quick_stop"): State.SWITCH_ON_DISABLED,
    (State.OPERATION_ENABLED, "switch_on"): State.SWITCHED_ON,
    (State.OPERATION_ENABLED, "shutdown"): State.READY_TO_SWITCH_ON,
    (State.OPERATION_ENABLED, "disable_voltage"): State.SWITCH_ON_DISABLED,
    (State.OPERATION_ENABLED, "quick_stop"): State.QUICK_STOP_ACTIVE,
    (State.QUICK_STOP_ACTIVE, "disable_voltage"): State.SWITCH_ON_DISABLED,
    (State.QUICK_STOP_ACTIVE, "enable_operation"): State.OPERATION_ENABLED,
}


def _status_bits(state: State) -> int:
    """The statusword of ``state`` without the warning bit."""
    sw = STATE_BITS[state] | SW_REMOTE
    if state in (State.OPERATION_ENABLED, State.SWITCHED_ON, State.READY_TO_SWITCH_ON):
        sw |= 0x10  # voltage enabled
    return sw


class Ds402Device:
    def __init__(self) -> None:
        self.state = State.SWITCH_ON_DISABLED  # after the automatic power-on transitions
        self._last_cw = 0
        self.fault_code = 0  #: EMCY error code of the active fault, 0 if none
        self.fault_cause_present = False

    @property
    def state(self) -> State:
        return self._state

    @state.setter
    def state(self, state: State) -> None:
        # what the emulator reads every cycle is worked out here, once per transition
        self._state = state
        self._status = _status_bits(state)
        self._in_fault = state == State.FAULT
        #: torque reaches the motor (*operation enabled*)
        self.torque_enabled = state == State.OPERATION_ENABLED

    @property
    def statusword(self) -> int:
        if self.fault_cause_present and not self._in_fault:
            return self._status | SW_WARNING
        return self._status

    def on_controlword(self, cw: int) -> None:
        rising_reset = bool(cw & 0x80) and not (self._last_cw & 0x80)
        self._last_cw = cw
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if rising_reset and self.state == State.FAULT and not self.fault_cause_present:
                self.state = State.SWITCH_ON_DISABLED
                self.fault_code = 0
            return
        cmd = _command(cw)
        if cmd is not None:
            self.state = _TRANSITIONS.get((self.state, cmd), self.state)

    def fault(self, code: int, cause_persists: bool = False) -> bool:
        """Enter fault reaction; True if this is a new fault (an EMCY is due)."""
        self.fault_cause_present = cause_persists
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return False
        self.state = State.FAULT_REACTION_ACTIVE
        self.fault_code = code
        return True

    def clear_cause(self) -> None:
        self.fault_cause_present = False

    def tick(self) -> None:
        """Once per cycle: fault reaction (torque off) completes into *fault*."""
        if self._state is State.FAULT_REACTION_ACTIVE:
            self.state = State.FAULT
