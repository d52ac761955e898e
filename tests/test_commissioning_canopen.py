"""Homing and the watchdog step on emulated CiA 402 drives (python-can's virtual bus).

The drives are the twin's motors behind ``twin.canopen_bench``; homing reads each
drive's touch probe (the index pulse) by SDO through the backend's encoder adapter,
and the watchdog step stops the controller's heartbeat. Wall clock: the drives judge
the heartbeat and the backend waits for their PDOs in real time.

Timed (why the module runs alone, ``WALL_CLOCK_MODULES``), as the watchdog's promise:
the drives quick-stop within their consumer time (0.5 s) of the heartbeat's cut, the
last heartbeat up to one period (0.1 s) before it: the test allows 0.39-0.55 s, measured
here 0.437-0.446 s with every core busy at nice 19.
"""

from __future__ import annotations

import numpy as np

from rehabpm.commissioning import Stop, home_by_index, open_cards, watchdog_test
from rehabpm.paths import DEPLOYMENTS
from test_commissioning import assert_safe, counts_error, misparked

FIVE_P = DEPLOYMENTS / "controllers" / "upv_5p_config1_pid.toml"


def on_canopen(tmp_path):
    path = tmp_path / "upv_5p_canopen.toml"
    text = FIVE_P.read_text()
    table = '\n\n[hardware]\nbackend = "canopen"'
    path.write_text(text.replace('robot = "upv_5p_config1"', 'robot = "upv_5p_config1"' + table))
    return path


def test_the_5p_homes_one_axis_at_a_time_on_emulated_canopen_drives(tmp_path) -> None:
    offsets_mm = [1.0, 0.8, -0.6, 0.3]
    twin = misparked("upv_5p_config1", offsets_mm)
    with open_cards(on_canopen(tmp_path), twin=twin) as cards:
        assert cards.backend.startswith("canopen (emulated")
        result = home_by_index(cards, patient_clear=True)
        assert result.ok, result.reason
        assert all(a.search.stop is Stop.INDEX and a.back.stop is Stop.DONE for a in result.axes)
        per_m = twin.robot.drives.motor_rad_per_m * twin.robot.cards.counts_per_motor_rad
        corrections = np.array([a.correction_m for a in result.axes])
        np.testing.assert_array_less(np.abs(corrections - np.array(offsets_mm) * 1e-3) * per_m, 1.0)
        # The backend's counters (position actual plus its preset) now read 0 at home.
        np.testing.assert_array_less(np.abs(counts_error(twin, cards)), 1.5)
    assert_safe(twin)


def test_the_watchdog_step_quick_stops_every_drive_within_its_heartbeat_timeout(tmp_path):
    twin = misparked("upv_5p_config1", [0.0, 0.0, 0.0, 0.0])
    with open_cards(on_canopen(tmp_path), twin=twin) as cards:
        result = watchdog_test(cards)
        timeout = cards.watchdog_timeout_s
    assert result.ok, result.detail
    assert "quick-stopped" in result.detail
    # The consumer time runs from the last heartbeat received, up to one heartbeat period
    # (0.1 s, the [hardware] default) before it stopped; then the cycle that noticed it.
    print(f"watchdog step: quick stop {result.data['cut_after_s']:.3f} s after the cut "
          f"(consumer time {timeout} s)")  # fmt: skip
    assert timeout - 0.1 - 0.01 < result.data["cut_after_s"] <= timeout + 0.05
    assert_safe(twin)


def test_hardware_check_talks_to_the_emulated_drives(tmp_path) -> None:
    from typer.testing import CliRunner

    from rehabpm.cli import app

    result = CliRunner().invoke(
        app, ["hardware", "check", "--deployment", str(on_canopen(tmp_path))]
    )
    assert result.exit_code == 0, result.output
    assert "6 of 6 checks passed" in result.output
    assert "every drive answers the cycle" in result.output
