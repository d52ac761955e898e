"""The deployment's ``[hardware]`` table and the limits refused before start (issue 17, 1)."""

from __future__ import annotations

import pytest

from rehabpm.hardware.backend import (
    AdvantechSettings,
    CanopenSettings,
    TwinSettings,
    command_limit_problems,
    hardware_settings,
)
from rehabpm.paths import PAPER_DEPLOYMENT
from rehabpm.rt import DeploymentError
from rehabpm.run import load_deployment, run_deployment


def with_hardware(tmp_path, table: str, replace: tuple[str, str] | None = None):
    text = PAPER_DEPLOYMENT.read_text()
    if replace is not None:
        assert replace[0] in text
        text = text.replace(*replace)
    path = tmp_path / "deployment.toml"
    path.write_text(text.replace('robot = "paper"', f'robot = "paper"\n\n{table}', 1))
    return path


def test_the_default_is_the_twin_and_each_backend_is_validated() -> None:
    assert hardware_settings(None) == TwinSettings()
    assert hardware_settings({}) == TwinSettings()
    assert isinstance(hardware_settings({"backend": "advantech"}), AdvantechSettings)
    canopen = hardware_settings({"backend": "canopen", "heartbeat_s": 0.05})
    assert isinstance(canopen, CanopenSettings)
    assert (canopen.interface, canopen.channel, canopen.node_ids) == ("virtual", None, [1, 2, 3, 4])
    with pytest.raises(ValueError, match=r"backend = 'ethercat' is not one of twin, advantech"):
        hardware_settings({"backend": "ethercat"}, "d.toml")
    with pytest.raises(ValueError, match=r"\(twin\): bus: Extra inputs are not permitted"):
        hardware_settings({"backend": "twin", "bus": "can0"})
    with pytest.raises(ValueError, match=r"\(canopen\): node_ids: List should have at least 4"):
        hardware_settings({"backend": "canopen", "node_ids": [1, 2]})
    with pytest.raises(ValueError, match=r"\(canopen\): node_ids.0: Input should be greater"):
        hardware_settings({"backend": "canopen", "node_ids": [0, 2, 3, 4]})
    with pytest.raises(ValueError, match="must be a table"):
        hardware_settings("twin")


def test_command_limits_beyond_the_dac_are_named() -> None:
    components = [
        ("pid", {"u_max_v": [50.0, 5.0, 5.0, 5.0]}),
        ("actuators", {"u_max_v": [5.0, 5.0, 5.0, 10.0]}),
        ("ik", {}),
    ]
    problems = command_limit_problems(components, (-5.0, 5.0))
    assert problems == [
        "pid.u_max_v[0] = 50 V is beyond the analog outputs' range [-5, 5] V",
        "actuators.u_max_v[3] = 10 V is beyond the analog outputs' range [-5, 5] V",
    ]
    assert command_limit_problems(components[1:], (-10.0, 10.0)) == []
    # A unipolar range cannot give the negative half of a symmetric limit.
    assert command_limit_problems([("pid", {"u_max_v": [1.0] * 4})], (0.0, 5.0))


def test_a_pid_asking_50_v_of_a_5_v_dac_is_refused_before_start(tmp_path) -> None:
    path = with_hardware(
        tmp_path, '[hardware]\nbackend = "twin"',
        ("u_max_v = [5.0, 5.0, 5.0, 5.0]", "u_max_v = [50.0, 5.0, 5.0, 5.0]"),
    )  # fmt: skip
    with pytest.raises(DeploymentError, match=r"pid\.u_max_v\[0\] = 50 V is beyond .* \[-5, 5\] V"):
        run_deployment(path, duration_s=0.01)


def test_an_unknown_backend_setting_is_refused_when_loading(tmp_path) -> None:
    path = with_hardware(tmp_path, '[hardware]\nbackend = "canopen"\nheartbeat_s = -1')
    with pytest.raises(DeploymentError, match=r"\[hardware\] \(canopen\): heartbeat_s"):
        load_deployment(path)


def test_the_twin_backend_runs_and_a_real_one_needs_the_confirmation_and_its_cards(tmp_path):
    run = run_deployment(with_hardware(tmp_path, '[hardware]\nbackend = "twin"'), duration_s=0.2)
    assert run.summary.status.value == "completed"
    advantech = with_hardware(tmp_path, '[hardware]\nbackend = "advantech"')
    with pytest.raises(DeploymentError, match=r"'advantech' talks to real hardware: confirm"):
        run_deployment(advantech, duration_s=0.2)
    from rehabpm.hardware.advantech.ports import find_pci_cards
    from rehabpm.hardware.advantech.registers import ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID

    if find_pci_cards(ADVANTECH_VENDOR_ID, PCI1720_DEVICE_ID):
        pytest.skip("Advantech cards on this machine: tests/test_hardware_real.py checks them")
    with pytest.raises(ValueError, match="found 0 PCI-1720 and 0 PCI-1784 on the PCI bus"):
        run_deployment(advantech, duration_s=0.2, realtime=True, real_hardware=True)
