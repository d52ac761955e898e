"""Test configuration: Hypothesis profile (seeded, reproducible) and shared fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

sys.path.insert(0, str(Path(__file__).parent))  # the shared strategies module

settings.register_profile(
    "rehabpm",
    derandomize=True,  # seeded: the same examples on every run and in CI
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("rehabpm")

REPO = Path(__file__).resolve().parents[1]
UPV_LAB = REPO.parent / "shared" / "data" / "upv-lab"


@pytest.fixture(scope="session")
def upv_lab_trajectory() -> tuple[np.ndarray, np.ndarray]:
    """The UPV lab's TRR8 reference: Cartesian rows ``(N, 4)`` and joint rows ``(N, 4)``."""
    cart = UPV_LAB / "ref_cart_TRR8_CF1_V1.txt"
    joints = UPV_LAB / "ref_qinde_TRR8_CF1_V1.txt"
    if not (cart.is_file() and joints.is_file()):
        pytest.skip(f"UPV lab reference trajectory not found in {UPV_LAB} (shared/data/upv-lab)")
    return np.loadtxt(cart), np.loadtxt(joints)
