"""rehabpm: software of the 4-DoF 3UPS+RPU parallel manipulator for lower-limb rehabilitation."""

from rehabpm.geometry import Geometry

__all__ = ["Geometry", "__version__"]
__version__ = "0.1.0"
