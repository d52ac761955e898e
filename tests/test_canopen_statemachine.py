"""The CiA 402 state machine, exhaustively: every state against every command."""

from __future__ import annotations

import itertools

import pytest

from rehabpm.hardware.canopen.statemachine import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    AbortOption,
    Cia402StateMachine,
    Command,
    State,
    decode_command,
    state_from_statusword,
    statusword_of,
)

S = State
COMMAND_WORDS = {
    Command.SHUTDOWN: CW_SHUTDOWN,
    Command.SWITCH_ON: CW_SWITCH_ON,
    Command.ENABLE_OPERATION: CW_ENABLE_OPERATION,
    Command.DISABLE_VOLTAGE: CW_DISABLE_VOLTAGE,
    Command.QUICK_STOP: CW_QUICK_STOP,
}
# The expected table, written out from CiA 402's state diagram (None: refused).
EXPECTED = {
    S.SWITCH_ON_DISABLED: {Command.SHUTDOWN: S.READY_TO_SWITCH_ON},
    S.READY_TO_SWITCH_ON: {
        Command.SWITCH_ON: S.SWITCHED_ON,
        Command.ENABLE_OPERATION: S.SWITCHED_ON,
        Command.DISABLE_VOLTAGE: S.SWITCH_ON_DISABLED,
        Command.QUICK_STOP: S.SWITCH_ON_DISABLED,
    },
    S.SWITCHED_ON: {
        Command.ENABLE_OPERATION: S.OPERATION_ENABLED,
        Command.SHUTDOWN: S.READY_TO_SWITCH_ON,
        Command.DISABLE_VOLTAGE: S.SWITCH_ON_DISABLED,
        Command.QUICK_STOP: S.SWITCH_ON_DISABLED,
    },
    S.OPERATION_ENABLED: {
        Command.SWITCH_ON: S.SWITCHED_ON,
        Command.SHUTDOWN: S.READY_TO_SWITCH_ON,
        Command.DISABLE_VOLTAGE: S.SWITCH_ON_DISABLED,
        Command.QUICK_STOP: S.QUICK_STOP_ACTIVE,
    },
    S.QUICK_STOP_ACTIVE: {Command.DISABLE_VOLTAGE: S.SWITCH_ON_DISABLED},
    S.FAULT: {},
}


def machine_in(state: State) -> Cia402StateMachine:
    machine = Cia402StateMachine()
    machine.state = state
    return machine


@pytest.mark.parametrize(("state", "command"), list(itertools.product(EXPECTED, COMMAND_WORDS)))
def test_every_state_and_command_does_what_cia402_says(state: State, command: Command) -> None:
    machine = machine_in(state)
    moved = machine.on_controlword(COMMAND_WORDS[command])
    expected = EXPECTED[state].get(command)
    assert moved == (expected is not None)
    assert machine.state is (expected if expected is not None else state)


def test_enabling_takes_the_three_steps_in_order_and_refuses_a_skipped_one() -> None:
    machine = Cia402StateMachine()
    assert machine.state is S.SWITCH_ON_DISABLED
    assert not machine.on_controlword(CW_ENABLE_OPERATION)  # skipped shutdown and switch on
    assert not machine.on_controlword(CW_SWITCH_ON)  # skipped shutdown
    assert machine.state is S.SWITCH_ON_DISABLED and not machine.torque_allowed
    assert machine.on_controlword(CW_SHUTDOWN)
    assert machine.on_controlword(CW_SWITCH_ON)
    assert machine.on_controlword(CW_ENABLE_OPERATION)
    assert machine.state is S.OPERATION_ENABLED and machine.torque_allowed


def test_fault_reset_acts_on_the_rising_edge_of_bit_7_only() -> None:
    machine = machine_in(S.OPERATION_ENABLED)
    machine.on_controlword(CW_FAULT_RESET)  # high before the fault: no edge left
    machine.fault()
    assert machine.state is S.FAULT and not machine.torque_allowed
    assert not machine.on_controlword(CW_FAULT_RESET | CW_ENABLE_OPERATION)  # still high
    assert not machine.on_controlword(CW_ENABLE_OPERATION)  # no command leaves Fault
    assert machine.on_controlword(CW_FAULT_RESET)
    assert machine.state is S.SWITCH_ON_DISABLED
    assert not machine.on_controlword(CW_FAULT_RESET)  # held high: nothing more


@pytest.mark.parametrize("state", [s for s in State if s is not S.NOT_READY_TO_SWITCH_ON])
@pytest.mark.parametrize("option", list(AbortOption))
def test_a_lost_heartbeat_acts_as_the_abort_connection_option_says(
    state: State, option: AbortOption
) -> None:
    machine = machine_in(state)
    machine.heartbeat_lost(option)
    if option is AbortOption.NO_ACTION or state in (S.FAULT, S.SWITCH_ON_DISABLED):
        assert machine.state is state
    elif option is AbortOption.FAULT:
        assert machine.state is S.FAULT
    elif option is AbortOption.DISABLE_VOLTAGE:
        assert machine.state is S.SWITCH_ON_DISABLED
    elif state in (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE):
        assert machine.state is S.QUICK_STOP_ACTIVE
    else:
        assert machine.state is S.SWITCH_ON_DISABLED
    if option is not AbortOption.NO_ACTION:
        assert not machine.torque_allowed


def test_a_following_error_beyond_the_window_faults_only_when_enabled() -> None:
    machine = machine_in(S.OPERATION_ENABLED)
    assert not machine.check_following_error(100, 100)
    assert not machine.check_following_error(10**6, 0xFFFFFFFF)  # the check is off
    assert machine.check_following_error(-101, 100)
    assert machine.state is S.FAULT and machine.statusword & 0x2000
    off = machine_in(S.SWITCHED_ON)
    assert not off.check_following_error(10**6, 100) and off.state is S.SWITCHED_ON
    machine.on_controlword(CW_FAULT_RESET)
    assert not machine.statusword & 0x2000


@pytest.mark.parametrize("state", list(State))
def test_every_statusword_decodes_to_its_state(state: State) -> None:
    assert state_from_statusword(statusword_of(state)) is state
    assert state_from_statusword(statusword_of(state) | 0x0080 | 0x0800) is state  # warnings


def test_every_controlword_decodes_to_the_command_of_its_bits() -> None:
    for word in range(0x100):
        command = decode_command(word)
        if word & 0x80:
            assert command is Command.FAULT_RESET
        elif command is Command.ENABLE_OPERATION:
            assert word & 0x0F == 0x0F
        elif command is Command.SWITCH_ON:
            assert word & 0x0F == 0x07
        elif command is Command.SHUTDOWN:
            assert word & 0x07 == 0x06
        elif command is Command.QUICK_STOP:
            assert word & 0x06 == 0x02
        else:
            assert command is Command.DISABLE_VOLTAGE and not word & 0x02
