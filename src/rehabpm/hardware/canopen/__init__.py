"""CiA 402 drives over CANopen: the state machine, an emulated drive and the backend.

:mod:`.statemachine` is the CiA 402 device control as pure logic; :mod:`.emulator` is a
drive on the bus (canopen's ``LocalNode`` from the shipped :data:`EDS_PATH`) backed by
plain callables, so a test can put the twin or a simple model behind it;
:mod:`.backend` is the controller's side: start-up, the enable sequence, SYNC, heartbeat
and the card protocols of :mod:`rehabpm.hardware.cards` (docs/hardware.md, "CANopen
drives").
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["EDS_PATH"]

EDS_PATH = Path(__file__).with_name("drive.eds")
"""The EDS of the emulated drive, shipped in the package."""
