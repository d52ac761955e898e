"""The facade: ``import rehabpm`` gives a user's first names, typed, loaded when used."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import rehabpm
from rehabpm.paths import DEPLOYMENTS
from rehabpm.summary import RunSummary
from tests_paths import PAPER_PID

FIRST_NAMES = (
    "Robot", "Geometry", "Twin", "inverse", "forward", "load_deployment", "run_deployment",
    "RunSummary", "RunStatus",
)  # fmt: skip


def test_the_facade_names_what_a_first_script_needs():
    for name in FIRST_NAMES:
        assert name in rehabpm.__all__, name
        assert getattr(rehabpm, name) is not None
    assert rehabpm.run_deployment.__module__ == "rehabpm.run"
    assert rehabpm.RunStatus.FAULT.value == "fault"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        rehabpm.nope  # noqa: B018


def test_importing_the_package_loads_neither_mujoco_nor_the_runner():
    code = "import sys, rehabpm; print('mujoco' in sys.modules, 'rehabpm.run' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_a_summary_reads_back_from_its_json(tmp_path):
    run = rehabpm.run_deployment(PAPER_PID, duration_s=0.5, out_dir=tmp_path)
    summary = run.summary
    assert summary.status is rehabpm.RunStatus.COMPLETED
    assert summary.executor.kind is rehabpm.ExecutorKind.LOCKSTEP
    assert summary.tracking.rms_error_m.shape == (4,)
    assert np.all(summary.tracking.max_abs_error_m >= summary.tracking.rms_error_m)
    assert summary.safety.final_mode is rehabpm.SafetyMode.RUN
    assert summary.safety_events == summary.safety.events == ()
    assert not summary.faulted
    assert summary.twin_final.dac_volts.shape == (4,)
    stored = json.loads((tmp_path / "summary.json").read_text())
    assert stored == json.loads(json.dumps(summary.to_dict()))
    back = RunSummary.from_dict(stored)
    np.testing.assert_array_equal(back.tracking.rms_error_m, summary.tracking.rms_error_m)
    assert back.to_dict() == stored
    with pytest.raises(AttributeError):
        summary.status = rehabpm.RunStatus.FAULT  # frozen


def test_a_summary_with_wrong_shapes_is_refused(tmp_path):
    run = rehabpm.run_deployment(PAPER_PID, duration_s=0.05)
    broken = run.summary.to_dict()
    broken["tracking"]["rms_error_m"] = [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"tracking.rms_error_m: expected 4 numbers"):
        RunSummary.from_dict(broken)


def test_the_bundled_paths_are_the_checkout_s():
    from rehabpm.paths import PAPER_DEPLOYMENT, deployment_file

    assert PAPER_DEPLOYMENT == DEPLOYMENTS / "paper_pid.toml"
    assert PAPER_DEPLOYMENT.is_file()
    assert deployment_file("paper_pid_ros2") == DEPLOYMENTS / "paper_pid_ros2.toml"
    with pytest.raises(FileNotFoundError, match=r"no bundled deployment named 'nope' \(known: "):
        deployment_file("nope")
