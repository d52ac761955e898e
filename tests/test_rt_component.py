"""The component lifecycle of ``rehabpm.rt`` (Orocos RTT states), properties, names and ports."""

from __future__ import annotations

from typing import Annotated

import pytest
from pydantic import BaseModel, ConfigDict, Field

from rehabpm.rt import Component, ComponentError, ComponentState, NoProperties, PortSpec

PRE = ComponentState.PRE_OPERATIONAL
STOPPED = ComponentState.STOPPED
RUNNING = ComponentState.RUNNING
RT_ERROR = ComponentState.RUNTIME_ERROR
EXCEPTION = ComponentState.EXCEPTION


class Recorder(Component):
    """Records every hook it runs; ``configure_hook``/``start_hook`` answer as told."""

    inputs = (PortSpec("x", (2,), unit="m", required=False),)
    outputs = (PortSpec("y", (2,), unit="m"),)

    def __init__(self, name: str = "rec", *, configure_ok: bool = True, start_ok: bool = True):
        super().__init__(name)
        self.configure_ok = configure_ok
        self.start_ok = start_ok
        self.calls: list[str] = []

    def configure_hook(self) -> bool:
        self.calls.append("configure")
        return self.configure_ok

    def start_hook(self) -> bool:
        self.calls.append("start")
        return self.start_ok

    def update_hook(self) -> None:
        self.calls.append("update")

    def error_hook(self) -> None:
        self.calls.append("error")

    def stop_hook(self) -> None:
        self.calls.append("stop")

    def cleanup_hook(self) -> None:
        self.calls.append("cleanup")


class Faulty(Recorder):
    """``update_hook`` raises on its second call."""

    def update_hook(self) -> None:
        super().update_hook()
        if self.calls.count("update") == 2:
            raise RuntimeError("sensor on fire")


class OwnExceptionHook(Faulty):
    def exception_hook(self) -> None:
        self.calls.append("exception")


class SelfErroring(Recorder):
    """Calls ``self.error()`` on its second update."""

    def update_hook(self) -> None:
        super().update_hook()
        if self.calls.count("update") == 2:
            self.error("encoder lost")


class NeedsCard(Recorder):
    requires = ("card", "clock")

    def configure_hook(self) -> bool:
        self.seen = dict(self.resources)
        return super().configure_hook()


class Scaled(Component):
    class Properties(BaseModel):
        model_config = ConfigDict(extra="forbid")
        gain: Annotated[float, Field(gt=0.0)] = 1.0
        label: str = ""


class Plain(Component):
    """No ports, no properties."""


def running(component: Recorder) -> Recorder:
    assert component.configure() is True
    assert component.start() is True
    assert component.state is RUNNING
    return component


# -- lifecycle ----------------------------------------------------------------- #


def test_full_lifecycle_walks_the_states_and_runs_each_hook_once() -> None:
    c = Recorder()
    assert c.state is PRE
    assert not c.is_active
    assert c.configure() is True
    assert c.state is STOPPED
    assert not c.is_active
    assert c.start() is True
    assert c.state is RUNNING
    assert c.is_active
    c.update()
    assert c.stop() is True
    assert c.state is STOPPED
    assert c.cleanup() is True
    assert c.state is PRE
    assert c.calls == ["configure", "start", "update", "stop", "cleanup"]
    assert repr(c) == "Recorder('rec', PreOperational)"


def test_configure_again_from_stopped_runs_the_hook_again() -> None:
    c = Recorder()
    c.configure()
    assert c.configure() is True
    assert c.state is STOPPED
    assert c.calls == ["configure", "configure"]


@pytest.mark.parametrize("state", [PRE, STOPPED])
def test_update_outside_running_runs_no_hook(state) -> None:
    c = Recorder()
    if state is STOPPED:
        c.configure()
    c.calls.clear()
    c.update()
    assert c.calls == []
    assert c.state is state


@pytest.mark.parametrize(
    ("refuse", "transitions", "kept"),
    [
        ("configure_ok", ["configure"], PRE),
        ("start_ok", ["configure", "start"], STOPPED),
    ],
)
def test_hook_returning_false_keeps_the_state(refuse, transitions, kept) -> None:
    c = Recorder(**{refuse: False})
    results = [getattr(c, t)() for t in transitions]
    assert results[-1] is False
    assert c.state is kept
    assert c.calls == transitions


@pytest.mark.parametrize(
    ("steps", "transition", "message"),
    [
        ([], "start", "rec: cannot start in state PreOperational (needs Stopped)"),
        ([], "stop", "rec: cannot stop in state PreOperational (needs Running or RunTimeError)"),
        ([], "cleanup", "rec: cannot cleanup in state PreOperational (needs Stopped)"),
        (
            ["configure"],
            "stop",
            "rec: cannot stop in state Stopped (needs Running or RunTimeError)",
        ),
        (
            ["configure", "start"],
            "configure",
            "rec: cannot configure in state Running (needs PreOperational or Stopped)",
        ),
        (["configure", "start"], "start", "rec: cannot start in state Running (needs Stopped)"),
        (["configure", "start"], "cleanup", "rec: cannot cleanup in state Running (needs Stopped)"),
    ],
)
def test_illegal_transition_raises_naming_the_state(steps, transition, message) -> None:
    c = Recorder()
    for step in steps:
        getattr(c, step)()
    before, calls = c.state, list(c.calls)
    with pytest.raises(ComponentError) as info:
        getattr(c, transition)()
    assert str(info.value) == message
    assert c.state is before
    assert c.calls == calls


# -- exceptions and run-time errors ------------------------------------------- #


def test_exception_in_update_moves_to_exception_runs_default_hook_and_propagates() -> None:
    c = running(Faulty("bad"))
    c.update()
    with pytest.raises(RuntimeError, match="sensor on fire"):
        c.update()
    assert c.state is EXCEPTION
    assert c.error_reason == "RuntimeError: sensor on fire"
    assert not c.is_active
    # the default exception_hook calls stop_hook (safe outputs)
    assert c.calls == ["configure", "start", "update", "update", "stop"]
    c.update()  # no hook runs in Exception
    assert c.calls[-1] == "stop"
    with pytest.raises(ComponentError, match="cannot stop in state Exception"):
        c.stop()


def test_overridden_exception_hook_replaces_the_default() -> None:
    c = running(OwnExceptionHook("bad"))
    c.update()
    with pytest.raises(RuntimeError):
        c.update()
    assert c.state is EXCEPTION
    assert c.calls == ["configure", "start", "update", "update", "exception"]


def test_error_moves_to_runtime_error_and_error_hook_replaces_update_hook() -> None:
    c = running(SelfErroring("enc"))
    for _ in range(4):
        c.update()
    assert c.state is RT_ERROR
    assert c.error_reason == "encoder lost"
    assert c.is_active
    assert c.calls == ["configure", "start", "update", "update", "error", "error"]
    assert c.stop() is True
    assert c.state is STOPPED
    assert c.calls[-1] == "stop"


@pytest.mark.parametrize("steps", [[], ["configure"]])
def test_error_outside_running_is_ignored(steps) -> None:
    c = Recorder()
    for step in steps:
        getattr(c, step)()
    state = c.state
    c.error("ignored")
    assert c.state is state
    assert c.error_reason == ""


def test_recover_from_runtime_error_returns_to_running() -> None:
    c = running(SelfErroring("enc"))
    c.update()
    c.update()
    assert c.state is RT_ERROR
    assert c.recover() is True
    assert c.state is RUNNING
    assert c.error_reason == ""
    c.update()
    assert c.calls[-1] == "update"


def test_recover_from_exception_runs_cleanup_and_returns_to_preoperational() -> None:
    c = running(Faulty("bad"))
    c.update()
    with pytest.raises(RuntimeError):
        c.update()
    assert c.recover() is True
    assert c.state is PRE
    assert c.calls[-2:] == ["stop", "cleanup"]
    # and the component can be brought up again
    assert c.configure() is True
    assert c.start() is True
    assert c.error_reason == ""


@pytest.mark.parametrize("steps", [[], ["configure"], ["configure", "start"]])
def test_recover_in_other_states_does_nothing(steps) -> None:
    c = Recorder()
    for step in steps:
        getattr(c, step)()
    state, calls = c.state, list(c.calls)
    assert c.recover() is False
    assert c.state is state
    assert c.calls == calls


# -- resources, properties, names, ports --------------------------------------- #


@pytest.mark.parametrize(
    ("resources", "message"),
    [
        (None, "needs the resources ['card', 'clock']; given: none"),
        ({"clock": 1}, "needs the resources ['card']; given: ['clock']"),
        ({"card": 1, "other": 2}, "needs the resources ['clock']; given: ['card', 'other']"),
    ],
)
def test_missing_resources_raise_naming_them(resources, message) -> None:
    c = NeedsCard("io")
    with pytest.raises(ComponentError) as info:
        c.configure(resources)
    assert str(info.value) == f"io (NeedsCard) {message}"
    assert c.state is PRE
    assert c.calls == []


def test_resources_given_reach_configure_hook() -> None:
    c = NeedsCard("io")
    assert c.configure({"card": "dac", "clock": "clk", "spare": 3}) is True
    assert c.seen == {"card": "dac", "clock": "clk", "spare": 3}
    assert c.resources["card"] == "dac"


@pytest.mark.parametrize(
    ("given", "gain", "label"),
    [
        (None, 1.0, ""),
        ({}, 1.0, ""),
        ({"gain": 2}, 2.0, ""),
        ({"gain": 0.5, "label": "left"}, 0.5, "left"),
    ],
)
def test_properties_are_validated_with_defaults(given, gain, label) -> None:
    c = Scaled("amp", given)
    assert isinstance(c.properties, Scaled.Properties)
    assert c.properties.gain == gain
    assert c.properties.label == label


def test_properties_model_instance_is_taken_as_is() -> None:
    props = Scaled.Properties(gain=3.0)
    assert Scaled("amp", props).properties is props


@pytest.mark.parametrize(
    ("cls", "given", "detail"),
    [
        (Scaled, {"gain": -1.0}, "gain: Input should be greater than 0"),
        (Scaled, {"gain": 0.0}, "gain: Input should be greater than 0"),
        (Scaled, {"gain": "high"}, "gain: Input should be a valid number"),
        (Scaled, {"label": 5}, "label: Input should be a valid string"),
        (Scaled, {"gian": 2.0}, "gian: Extra inputs are not permitted"),
        (Plain, {"anything": 1}, "anything: Extra inputs are not permitted"),
    ],
)
def test_bad_property_raises_naming_component_and_field(cls, given, detail) -> None:
    with pytest.raises(ComponentError) as info:
        cls("amp", given)
    message = str(info.value)
    assert message.startswith(f"component 'amp' ({cls.__name__}): ")
    assert detail in message


def test_default_properties_model_is_empty_and_strict() -> None:
    assert Component.Properties is NoProperties
    assert NoProperties.model_fields == {}
    assert Plain("p").properties == NoProperties()


@pytest.mark.parametrize(
    ("inputs", "outputs", "names"),
    [
        (("v",), ("v",), "['v', 'v']"),
        (("a", "a"), (), "['a', 'a']"),
        ((), ("q", "dq", "q"), "['q', 'dq', 'q']"),
    ],
)
def test_duplicate_port_names_are_rejected(inputs, outputs, names) -> None:
    cls = type(
        "Clash",
        (Component,),
        {
            "inputs": tuple(PortSpec(n, (1,)) for n in inputs),
            "outputs": tuple(PortSpec(n, (1,)) for n in outputs),
        },
    )
    with pytest.raises(ComponentError) as info:
        cls("clash")
    assert str(info.value) == f"Clash: port names must be unique, got {names}"


@pytest.mark.parametrize("name", ["", "1st", "a.b", "a b", "a-b", "pid/1"])
def test_bad_component_names_are_rejected(name) -> None:
    with pytest.raises(ComponentError) as info:
        Recorder(name)
    assert str(info.value) == f"component name {name!r} must be an identifier"


@pytest.mark.parametrize("name", ["src", "_private", "pid2", "Encoder"])
def test_identifier_names_are_accepted(name) -> None:
    assert Recorder(name).name == name


def test_port_lookup_and_messages() -> None:
    c = Recorder("rec")
    assert c.input("x").full_name == "rec.x"
    assert c.output("y").full_name == "rec.y"
    with pytest.raises(ComponentError, match=r"rec: no input port 'y' \(inputs: x\)"):
        c.input("y")
    with pytest.raises(ComponentError, match=r"rec: no output port 'x' \(outputs: y\)"):
        c.output("x")
    with pytest.raises(ComponentError, match=r"no input port 'x' \(inputs: none\)"):
        Scaled("s").input("x")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "a.b", "shape": (1,)}, "port name 'a.b' must be an identifier"),
        ({"name": "q", "shape": (1,), "dtype": "float32"}, "dtype 'float32' not one of"),
        ({"name": "q", "shape": (0,)}, "shape (0,) must be positive integers"),
        ({"name": "q", "shape": (2, -1)}, "shape (2, -1) must be positive integers"),
        ({"name": "q", "shape": (2.0,)}, "shape (2.0,) must be positive integers"),
    ],
)
def test_bad_port_spec_is_rejected(kwargs, message) -> None:
    with pytest.raises(ValueError) as info:
        PortSpec(**kwargs)
    assert message in str(info.value)


@pytest.mark.parametrize(
    ("spec", "text"),
    [
        (PortSpec("y", (2,), unit="m"), "y [2 float64, m]"),
        (PortSpec("pose", (4,), unit="m,m,rad,rad"), "pose [4 float64, m,m,rad,rad]"),
        (PortSpec("mask", (3, 2), dtype="bool"), "mask [3x2 bool, -]"),
        (PortSpec("n", (), dtype="int64"), "n [scalar int64, -]"),
    ],
)
def test_port_spec_describe(spec, text) -> None:
    assert spec.describe() == text
