"""Deployment files (TOML): what loads, and errors that name the file and the key."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field

from rehabpm.rt import (
    Activity,
    Component,
    ConnectionSpec,
    Deployment,
    DeploymentError,
    LockstepExecutor,
    OverrunPolicy,
    PortSpec,
)
from rehabpm.rt.ports import BufferConnection, LatestConnection


class Source(Component):
    outputs = (PortSpec("y", (2,), unit="m"),)

    def configure_hook(self) -> bool:
        self.count = 0
        return True

    def update_hook(self) -> None:
        self.count += 1
        self.output("y").write([self.count, -self.count])


class Gain(Component):
    inputs = (PortSpec("x", (2,), unit="m"),)
    outputs = (PortSpec("y", (2,), unit="m"),)

    class Properties(BaseModel):
        model_config = ConfigDict(extra="forbid")
        k: Annotated[float, Field(gt=0.0)] = 1.0

    def update_hook(self) -> None:
        _, x = self.input("x").read()
        self.output("y").write(self.properties.k * x)


class Sink(Component):
    inputs = (PortSpec("x", (2,), unit="m"),)


REGISTRY = {"Source": Source, "Gain": Gain, "Sink": Sink}

FULL = """\
name = "demo"
description = "a test deployment"
robot = "paper"

[activity]
period_s = 0.002
executor = "realtime"
priority = 50
cpu = 1
lock_memory = false
overrun_policy = "skip"
fault_after = 4

[[component]]
name = "sink"
type = "Sink"

[[component]]
name = "gain"
type = "Gain"
[component.properties]
k = 2.5

[[component]]
name = "src"
type = "Source"

[[connection]]
from = "src.y"
to = "gain.x"

[[connection]]
from = "gain.y"
to = "sink.x"
kind = "buffer"
size = 4
delayed = false

[trace]
ports = ["src.y", "gain.y"]

[plant]
seed = 7
"""

MINIMAL = """\
name = "tiny"

[activity]
period_s = 0.001

[[component]]
name = "src"
type = "Source"
"""


def write(tmp_path, text: str, name: str = "deploy.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_full_file_loads_every_field(tmp_path) -> None:
    path = write(tmp_path, FULL)
    d = Deployment.load(path, REGISTRY)
    assert d.name == "demo"
    assert d.description == "a test deployment"
    assert d.source == path
    assert d.activity == Activity(
        period_s=0.002,
        executor="realtime",
        priority=50,
        cpu=1,
        lock_memory=False,
        overrun_policy="skip",
        fault_after=4,
    )
    assert d.overrun_policy is OverrunPolicy.SKIP
    assert d.trace_ports == ["src.y", "gain.y"]
    assert d.extra == {"robot": "paper", "plant": {"seed": 7}}
    assert d.connections == [
        ConnectionSpec("src.y", "gain.x"),
        ConnectionSpec("gain.y", "sink.x", kind="buffer", size=4, delayed=False),
    ]


def test_minimal_file_takes_the_defaults(tmp_path) -> None:
    d = Deployment.load(write(tmp_path, MINIMAL), REGISTRY)
    a = d.activity
    assert (a.period_s, a.executor, a.priority, a.cpu) == (0.001, "lockstep", None, None)
    assert (a.lock_memory, a.overrun_policy, a.fault_after) == (True, "count", 10)
    assert d.overrun_policy is OverrunPolicy.COUNT
    assert d.description == ""
    assert d.trace_ports == []
    assert d.connections == []
    assert d.extra == {}


def test_build_gives_fresh_connected_instances_in_data_flow_order(tmp_path) -> None:
    d = Deployment.load(write(tmp_path, FULL), REGISTRY)
    g1, g2 = d.build(), d.build()
    assert [c.name for c in g1.order] == ["src", "gain", "sink"]
    assert [type(c) for c in g1.order] == [Source, Gain, Sink]
    assert g1.by_name["gain"].properties.k == 2.5
    assert g1.by_name["src"] is not g2.by_name["src"]
    assert isinstance(g1.by_name["gain"].input("x").connection, LatestConnection)
    link = g1.by_name["sink"].input("x").connection
    assert isinstance(link, BufferConnection)
    assert link.size == 4


def test_loaded_deployment_runs_with_its_trace(tmp_path) -> None:
    d = Deployment.load(write(tmp_path, FULL), REGISTRY)
    ex = LockstepExecutor(d.build(), period_s=d.activity.period_s, trace=d.trace_ports)
    result = ex.run(0.01)
    assert result.status == "completed"
    assert result.cycles == 5
    k = np.arange(1, 6, dtype=float)
    np.testing.assert_array_equal(result.trace["src.y"], np.column_stack([k, -k]))
    np.testing.assert_array_equal(result.trace["gain.y"], 2.5 * np.column_stack([k, -k]))


def test_from_mapping_without_a_file() -> None:
    raw = {
        "name": "mem",
        "activity": {"period_s": 0.01},
        "component": [{"name": "a", "type": "Source"}, {"name": "b", "type": "Sink"}],
        "connection": [{"from": "a.y", "to": "b.x", "delayed": True}],
    }
    d = Deployment.from_mapping(raw, REGISTRY)
    assert d.source is None
    assert d.connections == [ConnectionSpec("a.y", "b.x", delayed=True)]
    with pytest.raises(DeploymentError) as info:
        Deployment.from_mapping({**raw, "activity": {}}, REGISTRY)
    assert str(info.value).startswith("deployment: invalid deployment\n")
    assert "activity.period_s: Field required" in str(info.value)


@pytest.mark.parametrize(
    ("old", "new", "key", "expected"),
    [
        ("period_s = 0.002\n", "", "activity.period_s", "Field required"),
        ("period_s = 0.002", "period_s = -0.001", "activity.period_s", "greater than 0"),
        ("period_s = 0.002", "period_s = 0.0", "activity.period_s", "greater than 0"),
        ("period_s = 0.002", "period_s = 2.0", "activity.period_s", "less than or equal to 1"),
        ("period_s = 0.002", "period_s = nan", "activity.period_s", "finite number"),
        ("period_s = 0.002", 'period_s = "fast"', "activity.period_s", "valid number"),
        (
            'executor = "realtime"',
            'executor = "turbo"',
            "activity.executor",
            "'lockstep' or 'realtime'",
        ),
        (
            'overrun_policy = "skip"',
            'overrun_policy = "ignore"',
            "activity.overrun_policy",
            "'count', 'skip' or 'fault'",
        ),
        ("priority = 50", "priority = 0", "activity.priority", "greater than or equal to 1"),
        ("priority = 50", "priority = 100", "activity.priority", "less than or equal to 99"),
        ("cpu = 1", "cpu = -1", "activity.cpu", "greater than or equal to 0"),
        ("fault_after = 4", "fault_after = 0", "activity.fault_after", "greater than or equal"),
        (
            "fault_after = 4",
            "fault_after = 4\nperiod = 0.001",
            "activity.period",
            "Extra inputs are not permitted",
        ),
        ('name = "demo"\n', "", "name", "Field required"),
        (
            'name = "src"\ntype = "Source"\n',
            'name = "src"\n',
            "component.2.type",
            "Field required",
        ),
        (
            'name = "src"\ntype = "Source"\n',
            'name = "src"\ntype = "Source"\ncolour = "red"\n',
            "component.2.colour",
            "Extra inputs are not permitted",
        ),
        (
            'type = "Gain"',
            'type = "Amplifier"',
            "component[1] 'gain': unknown type 'Amplifier'",
            "(known: Gain, Sink, Source)",
        ),
        (
            "k = 2.5",
            "k = -1.0",
            "component[1]: component 'gain' (Gain): k",
            "Input should be greater than 0",
        ),
        (
            "k = 2.5",
            "gain = 2.5",
            "component[1]: component 'gain' (Gain): gain",
            "Extra inputs are not permitted",
        ),
        (
            'from = "src.y"',
            'from = "src.q"',
            "src.q -> gain.x",
            "src has no output port 'q'; its outputs: y",
        ),
        (
            'to = "gain.x"',
            'to = "nosuch.x"',
            "src.y -> nosuch.x",
            "'nosuch.x' is not 'component.port' of a declared component",
        ),
        (
            'to = "gain.x"',
            'to = "gain.y"',
            "src.y -> gain.y",
            "('y' is an output)",
        ),
        ("size = 4", "size = 0", "gain.y -> sink.x buffer[0]", "a buffer needs size >= 1"),
        ('kind = "buffer"', 'kind = "ring"', "connection.1.kind", "'latest' or 'buffer'"),
        ("delayed = false", "delay = false", "connection.1.delay", "Extra inputs"),
        ('from = "src.y"\n', "", "connection.0.from", "Field required"),
        ('ports = ["src.y", "gain.y"]', 'port = ["src.y"]', "trace.port", "Extra inputs"),
    ],
)
def test_invalid_file_names_file_and_key(tmp_path, old, new, key, expected) -> None:
    assert FULL.count(old) == 1
    path = write(tmp_path, FULL.replace(old, new), "broken.toml")
    with pytest.raises(DeploymentError) as info:
        Deployment.load(path, REGISTRY)
    message = str(info.value)
    assert message.startswith(f"{path}: ")
    assert key in message
    assert expected in message


def test_several_bad_components_are_all_listed(tmp_path) -> None:
    text = FULL.replace('type = "Gain"', 'type = "Amp"').replace('type = "Sink"', 'type = "Bin"')
    with pytest.raises(DeploymentError) as info:
        Deployment.load(write(tmp_path, text), REGISTRY)
    lines = str(info.value).splitlines()
    assert lines[0].endswith("deploy.toml: invalid components:")
    assert [line.strip() for line in lines[1:]] == [
        "component[0] 'sink': unknown type 'Bin' (known: Gain, Sink, Source)",
        "component[1] 'gain': unknown type 'Amp' (known: Gain, Sink, Source)",
    ]


def test_empty_component_list_is_refused(tmp_path) -> None:
    path = write(tmp_path, 'name = "x"\ncomponent = []\n[activity]\nperiod_s = 0.001\n')
    with pytest.raises(DeploymentError) as info:
        Deployment.load(path, REGISTRY)
    assert "component: List should have at least 1 item" in str(info.value)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[activity\nperiod_s = 0.001\n", "not valid TOML"),
        ('name = "a"\nname = "b"\n', "not valid TOML"),
        ("period_s: 0.001\n", "not valid TOML"),
    ],
)
def test_non_toml_file(tmp_path, text, expected) -> None:
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(DeploymentError) as info:
        Deployment.load(path, REGISTRY)
    assert str(info.value).startswith(f"{path}: {expected}")


@pytest.mark.parametrize("make", [lambda p: p / "missing.toml", lambda p: p])
def test_missing_or_unreadable_file(tmp_path, make) -> None:
    path = make(tmp_path)
    with pytest.raises(DeploymentError) as info:
        Deployment.load(path, REGISTRY)
    assert str(info.value).startswith(f"{path}: cannot read deployment (")


def test_binary_file_raises_deployment_error(tmp_path) -> None:
    path = tmp_path / "image.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(DeploymentError, match="not valid TOML"):
        Deployment.load(path, REGISTRY)


def test_a_refused_property_is_carried_as_a_structured_error():
    from rehabpm.components import REGISTRY
    from rehabpm.paths import PAPER_DEPLOYMENT
    from rehabpm.rt import Deployment, DeploymentError

    deployment = Deployment.load(PAPER_DEPLOYMENT, REGISTRY)
    with pytest.raises(DeploymentError) as caught:
        deployment.with_properties("pid", {"kp_v_per_m": [float("nan"), 1.0, 1.0, 1.0]})
    (refused,) = caught.value.component_errors
    assert refused.component == "pid"
    errors = refused.validation.errors()
    assert [(e["loc"], e["type"]) for e in errors] == [(("kp_v_per_m", 0), "finite_number")]
