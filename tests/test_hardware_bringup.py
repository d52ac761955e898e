"""The bring-up checks (hardware/bringup.py) on the twin, healthy and with faults injected."""

from __future__ import annotations

import numpy as np
import pytest

from rehabpm.hardware.bringup import check_cards
from rehabpm.hardware.cards import DigitalInputs
from rehabpm.robot import Robot
from rehabpm.twin import Twin


@pytest.fixture
def twin() -> Twin:
    return Twin(Robot.load("paper"))


def run_checks(twin: Twin, dio=None, wait=None) -> dict[str, tuple[bool, str]]:
    checks = check_cards(
        twin.encoder, twin.dac, dio or twin.dio,
        watchdog_timeout_s=twin.robot.cards.watchdog_timeout_s, wait=wait or twin.advance,
    )  # fmt: skip
    return {c.name: (c.ok, c.detail) for c in checks}


def test_a_healthy_twin_passes_every_check_and_is_left_safe(twin) -> None:
    results = run_checks(twin)
    assert len(results) == 7
    assert all(ok for ok, _ in results.values()), results
    assert results["watchdog relay opens when the toggling stops"][1].startswith("open 0.075 s")
    out = twin.dio.outputs()
    assert not out.brake_release and not out.amplifier_enable
    np.testing.assert_array_equal(twin.dac.read_back(), np.zeros(4))


def test_each_fault_fails_its_own_check(twin) -> None:
    twin.press_emergency_stop()
    twin.faults.stick_dac(1.0)
    jumps = []

    def wait(seconds: float) -> None:  # noise on channel 2 while the check waits
        if not jumps:
            twin.faults.encoder_jump(2, 500)
            jumps.append(seconds)
        twin.advance(seconds)

    results = run_checks(twin, wait=wait)
    failed = {name for name, (ok, _) in results.items() if not ok}
    assert failed == {"counters steady at rest", "analog outputs at 0 V", "emergency stop released"}
    assert results["analog outputs at 0 V"][1] == "read back [1.0, 1.0, 1.0, 1.0] V"
    assert "500" in results["counters steady at rest"][1]


class StuckRelay:
    """The twin's digital I/O, but the watchdog relay never opens (a welded contact)."""

    def __init__(self, dio) -> None:
        self._dio = dio

    def write(self, **outputs) -> None:
        self._dio.write(**outputs)

    def outputs(self):
        return self._dio.outputs()

    def read(self) -> DigitalInputs:
        inputs = self._dio.read()
        return DigitalInputs(inputs.emergency_stop, True, inputs.patient_stop)


def test_a_relay_that_never_opens_is_found(twin) -> None:
    results = run_checks(twin, StuckRelay(twin.dio))
    assert results["watchdog relay opens when the toggling stops"] == (
        False, "still closed 0.075 s after the last toggle (timeout 0.05 s)",
    )  # fmt: skip
    assert results["watchdog relay closes while toggled"][0]


# --------------------------------------------------------------------------- #
# rehabpm hardware list | check
# --------------------------------------------------------------------------- #


def cli(*args: str):
    from typer.testing import CliRunner

    from rehabpm.cli import app

    return CliRunner().invoke(app, list(args))


def test_hardware_list_names_every_backend() -> None:
    result = cli("hardware", "list")
    assert result.exit_code == 0, result.output
    for backend in ("twin", "advantech", "canopen"):
        assert backend in result.output


def test_hardware_check_on_the_twin_passes_seven_checks() -> None:
    from rehabpm.paths import PAPER_DEPLOYMENT

    result = cli("hardware", "check", "--deployment", str(PAPER_DEPLOYMENT))
    assert result.exit_code == 0, result.output
    assert "7 of 7 checks passed" in result.output


def test_hardware_check_on_real_cards_needs_the_confirmation_and_the_cards(tmp_path) -> None:
    from rehabpm.paths import PAPER_DEPLOYMENT

    path = tmp_path / "advantech.toml"
    path.write_text(PAPER_DEPLOYMENT.read_text().replace(
        'robot = "paper"', 'robot = "paper"\n\n[hardware]\nbackend = "advantech"', 1))  # fmt: skip
    refused = cli("hardware", "check", "--deployment", str(path))
    assert refused.exit_code == 2
    assert "confirm with --real-hardware" in refused.output
    from rehabpm.hardware.advantech.ports import find_pci_cards
    from rehabpm.hardware.advantech.registers import ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID

    if find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID):
        pytest.skip("Advantech cards on this machine: tests/test_hardware_real.py checks them")
    missing = cli("hardware", "check", "--deployment", str(path), "--real-hardware")
    assert missing.exit_code == 2
    assert "found 0 PCI-1720 and 0 PCI-1784 on the PCI bus" in missing.output
