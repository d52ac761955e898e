"""Ports and their freshness, and the graph: build-time checks and data-flow order."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rehabpm.rt import Component, ConnectionSpec, Freshness, Graph, GraphError, PortSpec
from rehabpm.rt.ports import BufferConnection, LatestConnection, OutputPort

NO_DATA, OLD, NEW = Freshness.NO_DATA, Freshness.OLD, Freshness.NEW


class Source(Component):
    outputs = (PortSpec("y", (2,), unit="m"),)


class IntSource(Component):
    outputs = (PortSpec("y", (2,), dtype="int64", unit="m"),)


class WideSource(Component):
    outputs = (PortSpec("y", (3,), unit="m"),)


class VoltSource(Component):
    outputs = (PortSpec("y", (2,), unit="V"),)


class Gain(Component):
    inputs = (PortSpec("x", (2,), unit="m"),)
    outputs = (PortSpec("y", (2,), unit="m"),)


class Sink(Component):
    inputs = (
        PortSpec("x", (2,), unit="m"),
        PortSpec("aux", (2,), unit="m", required=False),
    )


TYPES = {
    "src": Source,
    "src2": Source,
    "isrc": IntSource,
    "wide": WideSource,
    "volts": VoltSource,
    "gain": Gain,
    "g1": Gain,
    "g2": Gain,
    "g3": Gain,
    "sink": Sink,
}


def make(*names: str) -> list[Component]:
    """Fresh components; ``"name:type"`` overrides the type looked up by name."""
    out = []
    for text in names:
        name, _, kind = text.partition(":")
        out.append(TYPES[kind or name](name))
    return out


def C(source: str, target: str, **kw) -> ConnectionSpec:
    return ConnectionSpec(source, target, **kw)


def chain() -> Graph:
    return Graph(make("src", "gain", "sink"), [C("src.y", "gain.x"), C("gain.y", "sink.x")])


# -- ports and freshness ------------------------------------------------------- #


def test_latest_value_freshness_sequence() -> None:
    g = Graph(make("src", "sink"), [C("src.y", "sink.x")])
    out, inp = g.by_name["src"].output("y"), g.by_name["sink"].input("x")
    assert isinstance(inp.connection, LatestConnection)
    fresh, value = inp.read()
    assert fresh is NO_DATA
    assert value.tolist() == [0.0, 0.0]
    out.write([1.0, 2.0])
    fresh, value = inp.read()
    assert (fresh, value.tolist()) == (NEW, [1.0, 2.0])
    fresh, value = inp.read()
    assert (fresh, value.tolist()) == (OLD, [1.0, 2.0])
    out.write([3.0, 4.0])
    out.write([5.0, 6.0])  # latest value: the reader sees only the last write
    fresh, value = inp.read()
    assert (fresh, value.tolist()) == (NEW, [5.0, 6.0])
    assert inp.connection.dropped == 0


def test_output_write_copies_and_counts_samples() -> None:
    out = Source("src").output("y")
    data = np.array([1.5, -2.5])
    out.write(data)
    data[0] = 99.0
    assert out.value.tolist() == [1.5, -2.5]
    assert out.sequence == 1
    out.write(7.0)  # broadcast to the port's shape
    assert out.value.tolist() == [7.0, 7.0]
    assert out.sequence == 2


@pytest.mark.parametrize(
    ("writes", "reads", "dropped"),
    [
        (1, [1], 0),
        (2, [1, 2], 0),
        (3, [1, 2, 3], 0),
        (4, [2, 3, 4], 1),
        (6, [4, 5, 6], 3),
    ],
)
def test_buffer_of_three_queues_pops_oldest_and_drops_when_full(writes, reads, dropped) -> None:
    g = Graph(make("src", "sink"), [C("src.y", "sink.x", kind="buffer", size=3)])
    out, inp = g.by_name["src"].output("y"), g.by_name["sink"].input("x")
    link = inp.connection
    assert isinstance(link, BufferConnection)
    assert link.size == 3
    assert inp.read()[0] is NO_DATA
    for i in range(1, writes + 1):
        out.write([i, -i])
    assert link.pending == len(reads)
    assert link.dropped == dropped
    got = []
    for _ in reads:
        fresh, value = inp.read()
        got.append((fresh, value.tolist()))
    assert got == [(NEW, [r, -r]) for r in reads]
    assert link.pending == 0
    # empty after data: the last value again, as old
    for _ in range(2):
        fresh, value = inp.read()
        assert (fresh, value.tolist()) == (OLD, [reads[-1], -reads[-1]])
    assert link.dropped == dropped


def test_buffer_interleaved_writes_and_reads_keep_fifo_order() -> None:
    g = Graph(make("src", "sink"), [C("src.y", "sink.x", kind="buffer", size=3)])
    out, inp = g.by_name["src"].output("y"), g.by_name["sink"].input("x")
    out.write([1, 1])
    assert inp.read()[1].tolist() == [1, 1]
    for i in (2, 3, 4, 5):  # 2 is dropped when 5 arrives
        out.write([i, i])
    got = [(f, v[0]) for f, v in (inp.read() for _ in range(4))]
    assert got == [(NEW, 3.0), (NEW, 4.0), (NEW, 5.0), (OLD, 5.0)]
    assert inp.connection.dropped == 1


def test_unconnected_optional_input_reads_no_data() -> None:
    g = chain()
    aux = g.by_name["sink"].input("aux")
    assert aux.connection is None
    g.by_name["gain"].output("y").write([1.0, 1.0])
    for _ in range(2):
        fresh, value = aux.read()
        assert fresh is NO_DATA
        assert value.shape == (2,)
        assert value.dtype == np.float64
        assert value.tolist() == [0.0, 0.0]


def test_one_output_feeds_several_inputs_independently() -> None:
    g = Graph(
        make("src", "sink"),
        [C("src.y", "sink.x"), C("src.y", "sink.aux", kind="buffer", size=2)],
    )
    out, sink = g.by_name["src"].output("y"), g.by_name["sink"]
    out.write([1, 0])
    out.write([2, 0])
    assert sink.input("x").read()[0] is NEW
    assert sink.input("x").read()[0] is OLD
    assert [sink.input("aux").read()[1][0] for _ in range(2)] == [1.0, 2.0]


# -- build checks -------------------------------------------------------------- #

BUILD_ERRORS = {
    "unknown component": (
        ("src", "gain", "sink"),
        [C("nope.y", "gain.x"), C("gain.y", "sink.x")],
        "nope.y -> gain.x: 'nope.y' is not 'component.port' of a declared component",
    ),
    "endpoint without port": (
        ("src", "gain", "sink"),
        [C("src", "gain.x"), C("gain.y", "sink.x")],
        "src -> gain.x: 'src' is not 'component.port' of a declared component",
    ),
    "unknown output port": (
        ("src", "gain", "sink"),
        [C("src.z", "gain.x"), C("gain.y", "sink.x")],
        "src.z -> gain.x: src has no output port 'z'; its outputs: y",
    ),
    "unknown input port": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.u"), C("gain.y", "sink.x")],
        "src.y -> gain.u: gain has no input port 'u'; its inputs: x",
    ),
    "output named an input": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.x"), C("gain.x", "sink.x")],
        "gain.x -> sink.x: gain has no output port 'x' ('x' is an input); its outputs: y",
    ),
    "input named an output": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.y"), C("gain.y", "sink.x")],
        "src.y -> gain.y: gain has no input port 'y' ('y' is an output); its inputs: x",
    ),
    "input of a source": (
        ("src", "sink"),
        [C("sink.x", "src.y")],
        "sink.x -> src.y: src has no input port 'y' ('y' is an output); its inputs: none",
    ),
    "dtype mismatch": (
        ("isrc", "gain", "sink"),
        [C("isrc.y", "gain.x"), C("gain.y", "sink.x")],
        "isrc.y -> gain.x: dtype differs (isrc.y is 'int64', gain.x is 'float64')",
    ),
    "shape mismatch": (
        ("wide", "gain", "sink"),
        [C("wide.y", "gain.x"), C("gain.y", "sink.x")],
        "wide.y -> gain.x: shape differs (wide.y is (3,), gain.x is (2,))",
    ),
    "unit mismatch": (
        ("volts", "gain", "sink"),
        [C("volts.y", "gain.x"), C("gain.y", "sink.x")],
        "volts.y -> gain.x: unit differs (volts.y is 'V', gain.x is 'm')",
    ),
    "input connected twice": (
        ("src", "src2", "gain", "sink"),
        [C("src.y", "gain.x"), C("src2.y", "gain.x"), C("gain.y", "sink.x")],
        "gain.x has two connections (src.y and src2.y)",
    ),
    "required input unconnected": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.x")],
        "required input sink.x (x [2 float64, m]) is not connected",
    ),
    "algebraic loop of two": (
        ("g1", "g2"),
        [C("g1.y", "g2.x"), C("g2.y", "g1.x")],
        "algebraic loop g1 -> g2 -> g1 (declare one of its connections delayed)",
    ),
    "algebraic loop of three": (
        ("src", "g1", "g2", "g3", "sink"),
        [
            C("g1.y", "g2.x"),
            C("g2.y", "g3.x"),
            C("g3.y", "g1.x"),
            C("src.y", "sink.x"),
        ],
        "algebraic loop g1 -> g2 -> g3 -> g1 (declare one of its connections delayed)",
    ),
    "self loop": (
        ("gain",),
        [C("gain.y", "gain.x")],
        "algebraic loop gain -> gain (declare one of its connections delayed)",
    ),
    "duplicate component names": (
        ("src", "gain", "gain"),
        [C("src.y", "gain.x")],
        "component name 'gain' is used more than once",
    ),
    "buffer of size zero": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.x", kind="buffer"), C("gain.y", "sink.x")],
        "src.y -> gain.x buffer[0]: a buffer needs size >= 1, got 0",
    ),
    "buffer of negative size": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.x"), C("gain.y", "sink.x", kind="buffer", size=-2)],
        "gain.y -> sink.x buffer[-2]: a buffer needs size >= 1, got -2",
    ),
    "unknown connection kind": (
        ("src", "gain", "sink"),
        [C("src.y", "gain.x", kind="fifo"), C("gain.y", "sink.x")],
        "src.y -> gain.x: kind must be 'latest' or 'buffer', got 'fifo'",
    ),
}


@pytest.mark.parametrize(
    ("names", "connections", "expected"), BUILD_ERRORS.values(), ids=BUILD_ERRORS.keys()
)
def test_build_error_names_the_problem(names, connections, expected) -> None:
    components = make(*names)
    with pytest.raises(GraphError) as info:
        Graph(components, connections)
    message = str(info.value)
    assert message.startswith("the component graph is invalid:\n  ")
    assert expected in [line.strip() for line in message.splitlines()[1:]]
    # nothing is connected when the build fails
    assert all(p.connection is None for c in components for p in c.input_ports.values())


def test_build_lists_every_problem_at_once() -> None:
    connections = [
        C("nope.y", "g1.x"),
        C("volts.y", "g2.x"),
        C("g2.x", "sink.aux"),
        C("g1.y", "g3.x", kind="buffer", size=0),
    ]
    with pytest.raises(GraphError) as info:
        Graph(make("volts", "g1", "g2", "g3", "sink", "g3"), connections)
    lines = str(info.value).splitlines()
    assert lines[0] == "the component graph is invalid:"
    assert [line.strip() for line in lines[1:]] == [
        "component name 'g3' is used more than once",
        "nope.y -> g1.x: 'nope.y' is not 'component.port' of a declared component",
        "volts.y -> g2.x: unit differs (volts.y is 'V', g2.x is 'm')",
        "g2.x -> sink.aux: g2 has no output port 'x' ('x' is an input); its outputs: y",
        "g1.y -> g3.x buffer[0]: a buffer needs size >= 1, got 0",
        "required input g1.x (x [2 float64, m]) is not connected",
        "required input sink.x (x [2 float64, m]) is not connected",
    ]


@pytest.mark.parametrize("delayed_index", [0, 1])
def test_loop_is_accepted_through_a_delayed_connection(delayed_index) -> None:
    connections = [C("g1.y", "g2.x"), C("g2.y", "g1.x")]
    connections[delayed_index] = ConnectionSpec(
        connections[delayed_index].source, connections[delayed_index].target, delayed=True
    )
    g = Graph(make("g1", "g2"), connections)
    # the delayed connection's reader runs first
    expected = ["g2", "g1"] if delayed_index == 0 else ["g1", "g2"]
    assert [c.name for c in g.order] == expected
    assert [spec.describe() for spec, _ in g.links][delayed_index].endswith(" (delayed)")


def test_build_makes_one_link_per_connection() -> None:
    g = Graph(
        make("src", "gain", "sink"),
        [C("gain.y", "sink.x", kind="buffer", size=4), C("src.y", "gain.x")],
    )
    assert [(spec.describe(), link.kind) for spec, link in g.links] == [
        ("gain.y -> sink.x buffer[4]", "buffer"),
        ("src.y -> gain.x", "latest"),
    ]
    assert g.by_name["sink"].input("x").connection is g.links[0][1]
    assert g.links[1][1].source is g.by_name["src"].output("y")


@pytest.mark.parametrize("declared", list(itertools.permutations(["src", "gain", "sink"])))
def test_order_follows_data_flow_whatever_the_declaration(declared) -> None:
    g = Graph(make(*declared), [C("src.y", "gain.x"), C("gain.y", "sink.x")])
    assert [c.name for c in g.order] == ["src", "gain", "sink"]
    assert [c.name for c in g.components] == list(declared)


@pytest.mark.parametrize(
    ("declared", "connections", "order"),
    [
        (("c:src", "a:src", "b:volts"), [], ["c", "a", "b"]),
        (
            ("sink", "src2", "src", "g1", "g2"),
            [C("src.y", "sink.x"), C("src2.y", "g1.x"), C("src2.y", "g2.x")],
            ["src2", "src", "sink", "g1", "g2"],
        ),
        (
            ("g2", "g1", "src"),
            [C("src.y", "g1.x"), C("src.y", "g2.x")],
            ["src", "g2", "g1"],
        ),
    ],
)
def test_ties_keep_declaration_order(declared, connections, order) -> None:
    g = Graph(make(*declared), connections)
    assert [c.name for c in g.order] == order


# -- known defects (see the report) ---------------------------------------------- #


def test_loop_is_reported_when_a_downstream_component_is_declared_first() -> None:
    with pytest.raises(GraphError, match="algebraic loop g1 -> g2 -> g1"):
        Graph(
            make("sink", "g1", "g2"),
            [C("g1.y", "g2.x"), C("g2.y", "g1.x"), C("g1.y", "sink.x")],
        )


def test_duplicate_source_names_raise_graph_error() -> None:
    with pytest.raises(GraphError, match="component name 'src' is used more than once"):
        Graph([Source("src"), Source("src")], [])


def test_fast_writes_keep_the_port_checks() -> None:
    """Lists and float64 arrays take the port's fast path; every other value is still checked."""
    out = Source("src").output("y")
    out.write([1.0, 2])  # a list of numbers into a float port
    assert out.value.tolist() == [1.0, 2.0] and out.value.dtype == np.float64
    out.write(np.array([3, 4]))  # an int array: cast (same kind), as before
    assert out.value.tolist() == [3.0, 4.0]
    with pytest.raises(ValueError):
        out.write([1.0, 2.0, 3.0])  # wrong shape, list
    with pytest.raises(ValueError):
        out.write(np.zeros(3))  # wrong shape, array
    assert out.sequence == 2  # refused writes are not samples
    counter = OutputPort(PortSpec("n", (2,), "int64"), "src")
    with pytest.raises(TypeError):
        counter.write([1.5, 2.5])  # a float into an int port is refused
    with pytest.raises(TypeError):
        counter.write(np.array([1.5, 2.5]))


def test_a_reader_returns_what_read_returns() -> None:
    g = chain()
    sink = g.by_name["sink"]
    read_x, read_aux = sink.input("x").reader(), sink.input("aux").reader()
    assert read_aux() == (NO_DATA, sink.input("aux").read()[1])
    fresh, _ = read_x()
    assert fresh is NO_DATA
    g.by_name["gain"].output("y").write([2.0, 3.0])
    fresh, value = read_x()
    assert (fresh, value.tolist()) == (NEW, [2.0, 3.0])
    assert sink.input("x").read()[0] is OLD  # the same connection: seen once
