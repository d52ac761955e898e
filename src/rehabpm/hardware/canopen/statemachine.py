"""The CiA 402 drive state machine as pure logic: states, statusword, controlword commands.

What a CiA 402 drive does with its controlword (0x6040) and reports in its statusword
(0x6041), with nothing of CANopen in it: :mod:`rehabpm.hardware.canopen.emulator` runs one
per emulated drive, :mod:`rehabpm.hardware.canopen.backend` decodes the drives' statuswords
with :func:`state_from_statusword`.

The drive moves one step per command, as CiA 402's transitions are numbered: enabling from
*Switch on disabled* takes shutdown (0x06), switch on (0x07), enable operation (0x0F) in that
order; a command that is not a transition of the present state is refused (the state stays,
:meth:`Cia402StateMachine.on_controlword` returns False). Some drives let "switch on + enable
operation" (0x0F) jump from *Ready to switch on* straight to *Operation enabled*; this one
takes it as transition 3 only (to *Switched on*), so a skipped step is never hidden.
"""

from __future__ import annotations

import enum

__all__ = [
    "CW_DISABLE_VOLTAGE",
    "CW_ENABLE_OPERATION",
    "CW_FAULT_RESET",
    "CW_QUICK_STOP",
    "CW_SHUTDOWN",
    "CW_SWITCH_ON",
    "TOUCH_PROBE_INDEX",
    "TP_CONTINUOUS",
    "TP_ENABLE",
    "TP_POSITIVE_EDGE",
    "TP_TRIGGER_INDEX",
    "TP_TRIGGER_MASK",
    "TS_ENABLED",
    "TS_POSITIVE_STORED",
    "AbortOption",
    "Cia402StateMachine",
    "Command",
    "State",
    "decode_command",
    "state_from_statusword",
    "statusword_of",
]

CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07
CW_ENABLE_OPERATION = 0x0F
CW_DISABLE_VOLTAGE = 0x00
CW_QUICK_STOP = 0x02
CW_FAULT_RESET = 0x80
"""The controlword values of the commands (bit 7 is the fault reset, on its rising edge)."""

SW_REMOTE = 0x0200
"""Statusword bit 9: the drive obeys the controlword (always set by the emulated drive)."""

SW_FOLLOWING_ERROR = 0x2000
"""Statusword bit 13: a following error tripped the fault (mode-specific bit)."""


# 0x60B8 touch probe function (CiA 402), probe 1.
TP_ENABLE = 0x0001
TP_CONTINUOUS = 0x0002
"""Latch every pulse (else only the first after arming)."""
TP_TRIGGER_MASK = 0x000C
TP_TRIGGER_INDEX = 0x0004
"""Bits 2-3 = 01: trigger on the encoder's zero impulse (the index pulse)."""
TP_POSITIVE_EDGE = 0x0010
TOUCH_PROBE_INDEX = TP_ENABLE | TP_CONTINUOUS | TP_TRIGGER_INDEX | TP_POSITIVE_EDGE
"""Probe 1 latching every index pulse: what the controller's backend arms."""
# 0x60B9 touch probe status, probe 1.
TS_ENABLED = 0x0001
TS_POSITIVE_STORED = 0x0002


class State(enum.Enum):
    """The CiA 402 power states; the value is the statusword's state bits (0-3, 5, 6)."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008


class Command(enum.Enum):
    """The device-control commands coded in the controlword's bits 0-3 and 7."""

    SHUTDOWN = enum.auto()
    SWITCH_ON = enum.auto()  # also "disable operation" from Operation enabled
    ENABLE_OPERATION = enum.auto()
    DISABLE_VOLTAGE = enum.auto()
    QUICK_STOP = enum.auto()
    FAULT_RESET = enum.auto()


class AbortOption(enum.IntEnum):
    """0x6007 abort connection option code: what the drive does on a lost heartbeat."""

    NO_ACTION = 0
    FAULT = 1
    DISABLE_VOLTAGE = 2
    QUICK_STOP = 3


# Statusword masks: the first four states are told apart by bits 0-3 and 6, the others
# also need bit 5 (quick stop).
_MASK_SHORT = 0x004F
_MASK_LONG = 0x006F
_SHORT = {State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED, State.FAULT_REACTION_ACTIVE,
          State.FAULT}  # fmt: skip


def state_from_statusword(statusword: int) -> State | None:
    """The state a statusword reports, or None for a bit pattern that is no state."""
    for state in State:
        mask = _MASK_SHORT if state in _SHORT else _MASK_LONG
        if statusword & mask == state.value:
            return state
    return None


def statusword_of(state: State, *, following_error: bool = False) -> int:
    """The statusword the emulated drive reports in ``state``: the state bits, voltage
    enabled (bit 4) while the power stage is on, remote (bit 9), following error (bit 13)."""
    word = state.value | SW_REMOTE
    if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                 State.QUICK_STOP_ACTIVE):  # fmt: skip
        word |= 0x0010
    if following_error:
        word |= SW_FOLLOWING_ERROR
    return word


def decode_command(controlword: int) -> Command | None:
    """The command coded in a controlword's bits 0-3 (bit 7 clear), as CiA 402 tabulates
    them; FAULT_RESET whenever bit 7 is set (it acts on its rising edge only)."""
    if controlword & 0x80:
        return Command.FAULT_RESET
    if controlword & 0x02 == 0:
        return Command.DISABLE_VOLTAGE  # 0xxx xx0x
    if controlword & 0x04 == 0:
        return Command.QUICK_STOP  # 0xxx x01x
    if controlword & 0x01 == 0:
        return Command.SHUTDOWN  # 0xxx x110
    if controlword & 0x08 == 0:
        return Command.SWITCH_ON  # 0xxx 0111
    return Command.ENABLE_OPERATION  # 0xxx 1111


# (state, command) -> next state: CiA 402's transitions 2 to 12 (transition 16, quick stop
# back to Operation enabled, is not offered: a quick-stopped robot is disabled first).
_TRANSITIONS: dict[tuple[State, Command], State] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 2
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): State.SWITCHED_ON,  # 3
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): State.SWITCHED_ON,  # 3, one step
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,  # 4
    (State.OPERATION_ENABLED, Command.SWITCH_ON): State.SWITCHED_ON,  # 5
    (State.SWITCHED_ON, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 6
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 7
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # 7
    (State.OPERATION_ENABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,  # 8
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 9
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 10
    (State.SWITCHED_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # 10
    (State.OPERATION_ENABLED, Command.QUICK_STOP): State.QUICK_STOP_ACTIVE,  # 11
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,  # 12
}


class Cia402StateMachine:
    """One drive's CiA 402 state machine (plain state; the caller serialises its calls).

    It starts in *Switch on disabled* (transitions 0 and 1, initialisation, are done).
    """

    def __init__(self) -> None:
        self.state = State.SWITCH_ON_DISABLED
        self.following_error = False
        self._reset_bit = False

    @property
    def statusword(self) -> int:
        """The statusword of the present state (see :func:`statusword_of`)."""
        return statusword_of(self.state, following_error=self.following_error)

    @property
    def torque_allowed(self) -> bool:
        """Only in *Operation enabled* does the drive apply its target torque."""
        return self.state is State.OPERATION_ENABLED

    def on_controlword(self, controlword: int) -> bool:
        """Act on a written controlword; True when it made a transition.

        A command that is no transition of the present state leaves it unchanged (and
        returns False); the fault reset acts on the 0 -> 1 edge of bit 7 in *Fault* only.
        """
        reset = bool(controlword & CW_FAULT_RESET)
        rising = reset and not self._reset_bit
        self._reset_bit = reset
        if reset:
            if rising and self.state is State.FAULT:
                self.state = State.SWITCH_ON_DISABLED  # 15
                self.following_error = False
                return True
            return False
        command = decode_command(controlword)
        assert command is not None  # every word without bit 7 codes a command
        next_state = _TRANSITIONS.get((self.state, command))
        if next_state is None:
            return False
        self.state = next_state
        return True

    def fault(self) -> None:
        """A fault (transitions 13 and 14: the emulated drive's reaction, torque off and
        brake on, is immediate, so it passes through *Fault reaction active* at once)."""
        self.state = State.FAULT

    def heartbeat_lost(self, option: AbortOption) -> None:
        """The controller's heartbeat was not received for the consumer time: act as the
        abort connection option code (0x6007) says. Only a drive whose power stage is on
        has anything to stop."""
        if option is AbortOption.NO_ACTION or self.state in (State.FAULT,
                                                             State.SWITCH_ON_DISABLED):  # fmt: skip
            return
        if option is AbortOption.FAULT:
            self.fault()
        elif option is AbortOption.DISABLE_VOLTAGE:
            self.state = State.SWITCH_ON_DISABLED
        elif self.state is State.OPERATION_ENABLED:
            self.state = State.QUICK_STOP_ACTIVE  # 11
        elif self.state is not State.QUICK_STOP_ACTIVE:
            self.state = State.SWITCH_ON_DISABLED  # 7 or 10: quick stop with no motion

    def check_following_error(self, error_counts: int, window_counts: int) -> bool:
        """Fault when ``|error_counts|`` exceeds the following-error window (0x6065) while
        enabled; a window of 0xFFFFFFFF switches the check off (CiA 402). True on a fault."""
        if window_counts == 0xFFFFFFFF or self.state is not State.OPERATION_ENABLED:
            return False
        if abs(error_counts) > window_counts:
            self.following_error = True
            self.fault()
            return True
        return False
