"""Where the project's bundled files are: robot descriptions, deployments, patients, programs.

A source checkout keeps them in ``robots/``, ``deployments/``, ``patients/``
and ``programs/`` beside ``src/``; this module is the one place that knows
that layout.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "DEPLOYMENTS",
    "PAPER_DEPLOYMENT",
    "PATIENTS",
    "PROGRAMS",
    "REPO",
    "ROBOTS",
    "TRAJECTORIES",
    "deployment_file",
    "patient_file",
    "program_file",
    "trajectory_file",
]

REPO = Path(__file__).resolve().parents[2]
"""The source checkout this package is imported from."""

ROBOTS = REPO / "robots"
DEPLOYMENTS = REPO / "deployments"
PATIENTS = REPO / "patients"
"""Bundled patient files (pseudonymised presets, docs/patient.md)."""
PROGRAMS = (
    REPO / "programs"
    if (REPO / "programs").is_dir()
    else Path(__file__).resolve().parent / "programs"
)
"""Bundled therapy programs (docs/sessions.md); an installed wheel carries them in the package."""

TRAJECTORIES = (
    REPO / "trajectories"
    if (REPO / "trajectories").is_dir()
    else Path(__file__).resolve().parent / "trajectories"
)
"""Bundled reference trajectories (rows of poses, trajectories/README.md)."""

PAPER_DEPLOYMENT = DEPLOYMENTS / "paper_pid.toml"
"""The paper's control scheme (Fig. 7) with its PID, on the robot of the paper."""


def _bundled(folder: Path, name: str, what: str) -> Path:
    filename = name if name.endswith(".toml") else f"{name}.toml"
    path = folder / filename
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.toml"))
        raise FileNotFoundError(f"no bundled {what} named {name!r} (known: {', '.join(known)})")
    return path


def deployment_file(name: str) -> Path:
    """Path of a bundled deployment, e.g. ``deployment_file("paper_pid")``."""
    return _bundled(DEPLOYMENTS, name, "deployment")


def patient_file(name: str) -> Path:
    """Path of a bundled patient file, e.g. ``patient_file("healthy_adult")``."""
    return _bundled(PATIENTS, name, "patient")


def program_file(name: str) -> Path:
    """Path of a bundled therapy program, e.g. ``program_file("knee_rehab_basic")``."""
    return _bundled(PROGRAMS, name, "program")


def trajectory_file(name: str) -> Path:
    """A bundled reference trajectory by name (``"upv_labc_ref_cart"``), or a path to one."""
    candidate = Path(name)
    if candidate.suffix and candidate.is_file():
        return candidate
    path = TRAJECTORIES / (name if name.endswith(".txt") else f"{name}.txt")
    if not path.is_file():
        known = sorted(p.stem for p in TRAJECTORIES.glob("*.txt"))
        raise FileNotFoundError(
            f"no trajectory file {name!r}: not a file, nor a bundled one "
            f"(known: {', '.join(known)})"
        )
    return path
