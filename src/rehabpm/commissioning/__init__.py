"""The first days with the hardware: homing by index pulse and the guided bring-up steps.

Everything here talks to the card protocols only (``rehabpm.hardware.cards``), so it
runs the same on the twin, on emulated CANopen drives and on the real cards:

- :func:`open_cards` opens the cards a deployment's ``[hardware]`` names (a real
  backend only when the person at the robot confirms it);
- :func:`home_by_index` finds each joint's exact position from its index pulse;
- :func:`move_step`, :func:`brake_test`, :func:`watchdog_test`: the guided steps, with
  the dead-man hold of :class:`KeyHold`.

``rehabpm hardware home | step`` is the command line; docs/hardware.md the guide.
"""

from rehabpm.commissioning.cards import CardSet, RealHardwareNotConfirmedError, open_cards
from rehabpm.commissioning.deadman import KeyHold, NoTerminalError
from rehabpm.commissioning.homing import HomingRefusedError, HomingResult, home_by_index
from rehabpm.commissioning.motion import Motion, MotionRefusedError, Stop, move_axis
from rehabpm.commissioning.settings import CommissioningSettings, commissioning_settings
from rehabpm.commissioning.steps import StepResult, brake_test, move_step, watchdog_test

__all__ = [
    "CardSet",
    "CommissioningSettings",
    "HomingRefusedError",
    "HomingResult",
    "KeyHold",
    "Motion",
    "MotionRefusedError",
    "NoTerminalError",
    "RealHardwareNotConfirmedError",
    "StepResult",
    "Stop",
    "brake_test",
    "commissioning_settings",
    "home_by_index",
    "move_axis",
    "move_step",
    "open_cards",
    "watchdog_test",
]
