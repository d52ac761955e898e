"""The installed wheel works outside the checkout: its bundled robots, patients, programs,
deployments and trajectories are package data, and its version is the package's.

The wheel is built from this checkout without build isolation (hatchling is in the test
extra, so nothing is downloaded) and installed with ``--no-deps --no-index`` into a fresh
virtual environment that sees ``.venv``'s packages through a ``.pth`` file. A ``.pth`` line
only adds a folder to ``sys.path``: the ``.pth`` files inside that folder, among them the
editable install's link to ``src/``, are not read, so the environment imports the wheel's
``rehabpm`` and nothing of the checkout. Every command runs from a folder outside the
checkout, with ``PYTHONPATH`` unset.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

from tests_paths import REPO

COMMAND_TIMEOUT_S = 600.0
"""Generous: a command that hangs fails the test instead of the suite; none of these
assertions depends on how fast the machine is."""


def _run(command: list[str], *, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    done = subprocess.run(
        command, cwd=cwd, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S
    )
    assert done.returncode == 0, f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path, dict[str, str]]:
    """``(bin folder of the fresh environment, a working folder outside the checkout, env)``."""
    top = tmp_path_factory.mktemp("install")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    dist = top / "dist"
    _run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
         "--no-index", "--wheel-dir", str(dist), str(REPO)],
        cwd=top, env=env,
    )  # fmt: skip
    [wheel] = dist.glob("rehabpm-*.whl")
    environment = top / "venv"
    venv.create(environment, with_pip=True)
    python = environment / "bin" / "python"
    site = Path(
        _run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            cwd=top, env=env,
        ).stdout.strip()
    )  # fmt: skip
    (site / "rehabpm_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheel)],
         cwd=top, env=env)  # fmt: skip
    elsewhere = top / "elsewhere"
    elsewhere.mkdir()
    return environment / "bin", elsewhere, env


def test_the_wheel_s_package_is_imported_with_its_data_and_version(installed) -> None:
    bin_dir, elsewhere, env = installed
    probe = (
        "import json, rehabpm, rehabpm.paths as p; "
        "print(json.dumps({'file': rehabpm.__file__, 'version': rehabpm.__version__, "
        "'checkout': p.CHECKOUT and str(p.CHECKOUT), 'data': str(p.DATA), "
        "'robots': p.bundled_names(p.ROBOTS), 'patients': p.bundled_names(p.PATIENTS), "
        "'programs': p.bundled_names(p.PROGRAMS), "
        "'deployments': p.bundled_names(p.DEPLOYMENTS), "
        "'trajectories': p.bundled_names(p.TRAJECTORIES, '.txt')}))"
    )
    seen = json.loads(_run([str(bin_dir / "python"), "-c", probe], cwd=elsewhere, env=env).stdout)
    environment = bin_dir.parent.resolve()
    assert Path(seen["file"]).resolve().is_relative_to(environment), seen["file"]
    assert not Path(seen["file"]).resolve().is_relative_to(REPO)
    assert seen["checkout"] is None
    assert Path(seen["data"]).resolve().is_relative_to(environment)
    assert seen["version"] == _source_version()
    for folder in ("robots", "patients", "programs", "deployments"):
        checkout = sorted(
            p.stem for p in (REPO / "src" / "rehabpm" / "data" / folder).glob("*.toml")
        )
        assert seen[folder] == checkout != []
    assert seen["trajectories"] == ["upv_labc_ref_cart"]


def _source_version() -> str:
    namespace: dict[str, str] = {}
    exec((REPO / "src" / "rehabpm" / "version.py").read_text(), namespace)
    return namespace["__version__"]


def test_the_paper_s_experiment_runs_from_another_folder(installed, tmp_path) -> None:
    bin_dir, elsewhere, env = installed
    out = tmp_path / "paper"
    _run([str(bin_dir / "rehabpm"), "experiment", "paper", "--no-exercise", "--out", str(out)],
         cwd=elsewhere, env=env)  # fmt: skip
    assert (out / "report.html").is_file()
    for movement in ("movement_1", "movement_2"):
        summary = json.loads((out / movement / "summary.json").read_text())
        assert summary["status"] == "completed"
        # The version is the package's; an installed tree has no git revision.
        assert summary["software"] == {"rehabpm": _source_version(), "git": None}
        assert Path(summary["source"]).resolve().is_relative_to(bin_dir.parent.resolve())
        assert max(summary["tracking"]["rms_error_m"]) < 1e-3


def test_an_exercise_with_a_bundled_patient_runs_from_another_folder(installed, tmp_path) -> None:
    bin_dir, elsewhere, env = installed
    out = tmp_path / "knee"
    _run([str(bin_dir / "rehabpm"), "exercise", "run", "knee_flexion_extension",
          "--patient", "healthy_adult", "--set", '{"repetitions": 1, "warmup_repetitions": 0}',
          "--out", str(out)], cwd=elsewhere, env=env)  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["software"]["git"] is None
    assert (out / "report.html").is_file()
    assert (out / "metrics.json").is_file()


def test_the_console_s_database_is_made_from_another_folder(installed, tmp_path) -> None:
    bin_dir, elsewhere, env = installed
    db = tmp_path / "console.db"
    done = _run([str(bin_dir / "rehabpm"), "console", "--init", "--db", str(db)],
                cwd=elsewhere, env=env)  # fmt: skip
    assert "username: engineer" in done.stdout
    with sqlite3.connect(db) as connection:
        [(role,)] = connection.execute("SELECT role FROM accounts").fetchall()
        [(revision,)] = connection.execute("SELECT version_num FROM alembic_version").fetchall()
    assert role == "engineer"
    newest = max(
        p.name.split("_")[0]
        for p in (REPO / "src/rehabpm/sessions/migrations/versions").glob("0*.py")
    )
    assert revision == newest  # the wheel carries every migration


def test_a_study_of_one_run_runs_from_another_folder(installed, tmp_path) -> None:
    bin_dir, elsewhere, env = installed
    out = tmp_path / "study"
    _run([str(bin_dir / "rehabpm"), "study", "controllers", "--runs", "1", "--controllers", "pid",
          "--duration", "1", "--workers", "1", "--out", str(out)],
         cwd=elsewhere, env=env)  # fmt: skip
    study = json.loads((out / "study.json").read_text())
    assert (out / "report.html").is_file()
    assert len(study["runs"]) == 1
    assert study["runs"][0]["status"] == "completed"


def test_a_bundled_deployment_is_named_without_a_path(installed) -> None:
    bin_dir, elsewhere, env = installed
    done = _run([str(bin_dir / "rehabpm"), "inspect", "controllers/upv_5p_config1_labc"],
                cwd=elsewhere, env=env)  # fmt: skip
    assert "deployment 'upv_5p_config1_labc'" in done.stdout
    refused = subprocess.run(
        [str(bin_dir / "rehabpm"), "inspect", "../paper_pid"], cwd=elsewhere, env=env,
        capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S,
    )  # fmt: skip
    assert refused.returncode == 2
    message = " ".join(refused.stderr.replace("│", " ").split())  # out of click's box
    assert "../paper_pid: no such file, and no bundled deployment of that name" in message
