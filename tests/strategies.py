"""Shared Hypothesis strategies and the singularity-free regions around home.

The regions are boxes of poses ``(x, z, pitch, yaw)`` around each preset's home
in which ``det J`` keeps the home sign (``test_jacobian.py`` proves it on a
dense grid). The paper's geometry has Type II singular surfaces close to home
(MECHANISM.md, "Singularities"), so its box is small.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from rehabpm.geometry import Geometry

HOME_REGIONS = {
    # name: (low, high) of (x [m], z [m], pitch [rad], yaw [rad])
    "paper": ((-0.02, 0.64, -0.05, -0.05), (0.05, 0.75, 0.08, 0.05)),
    "upv_lab_config1": ((-0.10, 0.65, -0.05, -0.20), (0.10, 0.72, 0.15, 0.15)),
    "upv_5p_config1": ((-0.10, 0.88, -0.05, -0.15), (0.10, 0.98, 0.15, 0.10)),
}

GEOMETRIES = {
    "paper": Geometry.paper,
    "upv_lab_config1": Geometry.upv_lab_config1,
    "upv_5p_config1": Geometry.upv_5p_config1,
}


def geometry(name: str) -> Geometry:
    return GEOMETRIES[name]()


def poses_in_home_region(name: str) -> st.SearchStrategy[np.ndarray]:
    """Poses drawn uniformly-ish from the preset's singularity-free box."""
    low, high = HOME_REGIONS[name]
    return st.tuples(
        *(
            st.floats(lo, hi, allow_nan=False, allow_infinity=False)
            for lo, hi in zip(low, high, strict=True)
        )
    ).map(np.array)


def grid_in_home_region(name: str, n: int) -> np.ndarray:
    """A regular ``n^4`` grid over the box, shape ``(n**4, 4)``."""
    low, high = HOME_REGIONS[name]
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(low, high, strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)


def assert_within(actual: object, desired: object, atol: float) -> None:
    """``max |actual - desired| <= atol`` (absolute only: no relative slack), shapes broadcast."""
    actual, desired = np.broadcast_arrays(np.asarray(actual, float), np.asarray(desired, float))
    error = float(np.max(np.abs(actual - desired))) if actual.size else 0.0
    assert error <= atol, f"max abs error {error:.3e} > {atol:.1e}"
