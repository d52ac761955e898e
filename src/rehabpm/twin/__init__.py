"""The digital twin: MuJoCo multibody model, drives and the simulated cards.

``Twin(robot, seed=0)`` stands in for the robot behind the same card
interfaces (:mod:`rehabpm.hardware.cards`) the real one has.
"""

from rehabpm.twin.mjcf import ModelOptions, build_mjcf
from rehabpm.twin.twin import Twin, TwinOptions, TwinState

__all__ = ["ModelOptions", "Twin", "TwinOptions", "TwinState", "build_mjcf"]
