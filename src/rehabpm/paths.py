"""Where the project's bundled files are: robots, deployments, patients, programs, trajectories.

They are package data, in ``rehabpm/data/`` (one folder each), found through
:mod:`importlib.resources`: the same code reads them from a source checkout,
an editable install and an installed wheel. A source checkout also shows them
at its top (``robots/`` and the others are links into ``src/rehabpm/data/``),
where users find and edit them. This module is the one place that knows that
layout; a user's own files are named by their path and never looked up here.
"""

from __future__ import annotations

import subprocess
from importlib import resources
from pathlib import Path

__all__ = [
    "CHECKOUT",
    "DATA",
    "DEPLOYMENTS",
    "IMPORT_ROOT",
    "PAPER_DEPLOYMENT",
    "PATIENTS",
    "PROGRAMS",
    "REPO",
    "ROBOTS",
    "TRAJECTORIES",
    "BundledFileError",
    "bundled_names",
    "checkout_revision",
    "deployment_file",
    "patient_file",
    "program_file",
    "robot_file_path",
    "trajectory_file",
]


class BundledFileError(FileNotFoundError):
    """No bundled file of that name; the message lists the names there are."""


def _data_folder() -> Path:
    data = resources.files("rehabpm") / "data"
    # A wheel is always unpacked on disk (pip never installs zipped packages), so the
    # Traversable is a real folder; the rest of the code opens and globs paths.
    folder = Path(str(data))
    if not folder.is_dir():
        raise RuntimeError(f"rehabpm's bundled data folder is missing ({data}): reinstall rehabpm")
    return folder


DATA = _data_folder()
"""``rehabpm/data``: the bundled files, inside the package."""

ROBOTS = DATA / "robots"
"""Bundled robot descriptions (``*.toml``, their URDFs, the DDS configuration)."""
DEPLOYMENTS = DATA / "deployments"
"""Bundled deployments (component graphs, ``controllers/`` for the study)."""
PATIENTS = DATA / "patients"
"""Bundled patient files (pseudonymised presets, docs/patient.md)."""
PROGRAMS = DATA / "programs"
"""Bundled therapy programs (docs/sessions.md)."""
TRAJECTORIES = DATA / "trajectories"
"""Bundled reference trajectories (rows of poses, trajectories/README.md)."""

PAPER_DEPLOYMENT = DEPLOYMENTS / "paper_pid.toml"
"""The paper's control scheme (Fig. 7) with its PID, on the robot of the paper."""


def _source_checkout() -> Path | None:
    here = Path(__file__).resolve()
    top = here.parents[2]  # src/rehabpm/paths.py -> the checkout's top, when there is one
    if here.parent.parent.name == "src" and (top / "pyproject.toml").is_file():
        return top
    return None


IMPORT_ROOT = Path(__file__).resolve().parents[1]
"""The folder ``rehabpm`` is imported from (``src/`` of a checkout, or site-packages): what
a child process needs on its ``PYTHONPATH`` to import the same package."""

CHECKOUT = _source_checkout()
"""The source checkout this package is imported from, or ``None`` for an installed wheel."""

REPO = CHECKOUT if CHECKOUT is not None else Path(__file__).resolve().parent
"""The checkout's top (``CHECKOUT``), or the package's folder when installed. Kept for the
tests and benchmarks, which run from a checkout; package code uses the folders above."""


def checkout_revision() -> str | None:
    """``git describe --always --dirty`` of the source checkout, or ``None``: an installed
    package has no checkout (its version is :data:`rehabpm.version.__version__`), and a
    checkout without git gives none either."""
    if CHECKOUT is None or not (CHECKOUT / ".git").exists():
        return None
    try:
        return subprocess.run(
            ["git", "describe", "--always", "--dirty"], capture_output=True, text=True,
            check=True, timeout=10, cwd=CHECKOUT,
        ).stdout.strip() or None  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None


def bundled_names(folder: Path, suffix: str = ".toml") -> list[str]:
    """The names (file stems) of the bundled files of ``folder`` with ``suffix``."""
    return sorted(p.stem for p in folder.glob(f"*{suffix}"))


def _bundled(folder: Path, name: str, what: str, suffix: str = ".toml") -> Path:
    filename = name if name.endswith(suffix) else f"{name}{suffix}"
    path = folder / filename
    # A name, never a path: "../x" or "a/b" would leave the bundled folder.
    if Path(filename).name != filename or not path.is_file():
        known = ", ".join(bundled_names(folder, suffix))
        raise BundledFileError(f"no bundled {what} named {name!r} (known: {known})")
    return path


def robot_file_path(name: str) -> Path:
    """Path of a bundled robot description, e.g. ``robot_file_path("paper")``."""
    return _bundled(ROBOTS, name, "robot description")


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
    try:
        return _bundled(TRAJECTORIES, name, "trajectory", ".txt")
    except BundledFileError:
        known = ", ".join(bundled_names(TRAJECTORIES, ".txt"))
        raise BundledFileError(
            f"no trajectory file {name!r}: not a file, nor a bundled one (known: {known})"
        ) from None
