"""The layers of ``docs/architecture.md``, checked on every module's imports (AST).

An import may point down the layers or stay in its own layer, never up; and no
module imports a private module (``_x.py``) or a private name (``_x``) of
another package. Imports inside functions and under ``TYPE_CHECKING`` count
like the others: a hidden upward import is still an upward import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

LAYERS: tuple[tuple[str, frozenset[str]], ...] = (
    ("foundation", frozenset({"version", "paths", "schema", "lazy"})),
    ("framework and card protocols", frozenset({"rt", "hardware"})),
    (
        "model",
        frozenset(
            {"geometry", "kinematics", "robot", "trajectories", "commands", "analysis", "statics"}
            | {"patient", "dynamics"}
        ),
    ),
    ("descriptions, components, figures", frozenset({"description", "components", "reports"})),
    ("twin, recording, run records", frozenset({"twin", "recording", "summary"})),
    ("bridges", frozenset({"ros2", "distributed"})),
    ("runner", frozenset({"run"})),
    ("applications", frozenset({"launch", "experiments", "exercises", "commissioning"})),
    ("sessions", frozenset({"sessions", "study"})),
    ("console", frozenset({"console"})),
    ("interfaces", frozenset({"cli", "__init__"})),
)
"""Bottom first. ``__init__`` is the facade ``rehabpm/__init__.py``."""

LEVEL = {unit: level for level, (_, units) in enumerate(LAYERS) for unit in units}


def unit_of(module: str) -> str:
    """``rehabpm.twin.physics`` -> ``twin``; ``rehabpm`` (the facade) -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def package_of(module: str, is_package: bool) -> str:
    return module if is_package else module.rpartition(".")[0]


def imports_of(source: str) -> list[tuple[int, str, list[str]]]:
    """``(line, module, names)`` of every absolute ``rehabpm`` import in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "rehabpm" or node.module.startswith("rehabpm."):
                found.append((node.lineno, node.module, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("rehabpm."):
                    found.append((node.lineno, alias.name, []))
    return found


def violations(module: str, source: str, *, is_package: bool = False) -> list[str]:
    """What is wrong with the imports of ``module`` (its dotted name) whose text is ``source``."""
    problems = []
    here = unit_of(module)
    if here not in LEVEL:
        return [f"{module}: package {here!r} is in no layer (add it to LAYERS)"]
    own_package = package_of(module, is_package)
    for line, target, names in imports_of(source):
        targets = [target]
        if target == "rehabpm":  # ``from rehabpm import analysis`` names a module
            targets = [f"rehabpm.{n}" for n in names if n in LEVEL] or ["rehabpm"]
        for imported in targets:
            there = unit_of(imported)
            if there not in LEVEL:
                problems.append(f"{module}:{line}: imports {imported}, which is in no layer")
                continue
            if LEVEL[there] > LEVEL[here]:
                problems.append(
                    f"{module}:{line}: imports {imported} ({LAYERS[LEVEL[there]][0]}), "
                    f"above its own layer ({LAYERS[LEVEL[here]][0]})"
                )
            target_package = imported.rpartition(".")[0]
            private_module = any(p.startswith("_") for p in imported.split(".")[1:])
            outside = not (own_package + ".").startswith(target_package + ".")
            if private_module and outside:
                problems.append(f"{module}:{line}: imports the private module {imported}")
            private_names = [n for n in names if n.startswith("_") and n != "__version__"]
            if private_names and not (own_package + ".").startswith(imported + "."):
                if imported != own_package:
                    problems.append(
                        f"{module}:{line}: imports private names {private_names} of {imported}"
                    )
    return problems


def modules() -> list[tuple[str, Path]]:
    found = []
    for path in sorted((SRC / "rehabpm").rglob("*.py")):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found.append((".".join(parts), path))
    return found


def test_every_package_of_src_is_in_a_layer():
    units = {unit_of(name) for name, _ in modules()}
    assert units - set(LEVEL) == set()
    assert len(modules()) > 60


def test_no_module_imports_up_the_layers_or_into_private_modules():
    problems = []
    for name, path in modules():
        problems += violations(name, path.read_text(), is_package=path.name == "__init__.py")
    assert problems == []


@pytest.mark.parametrize(
    ("module", "source", "expected"),
    [
        # The framework must not know the twin; components must not know the twin either.
        ("rehabpm.rt.fake", "from rehabpm.twin import Twin\n", "above its own layer"),
        ("rehabpm.components.fake", "def f():\n    import rehabpm.twin.physics\n", "above"),
        ("rehabpm.kinematics.fake", "from rehabpm.run import run_deployment\n", "above"),
        ("rehabpm.recording.fake", "from rehabpm import __version__\n", "above"),
        # Another package's private module or private name.
        ("rehabpm.cli.fake", "from rehabpm.kinematics._core import JOINT_NAMES\n", "private"),
        ("rehabpm.robot", "from rehabpm.geometry import _format\n", "private names"),
        ("rehabpm.newthing", "import numpy\n", "in no layer"),
    ],
)
def test_the_check_fails_on_a_synthetic_bad_module(module, source, expected):
    found = violations(module, source)
    assert len(found) == 1, found
    assert expected in found[0]


def test_the_check_accepts_downward_and_package_private_imports():
    assert violations("rehabpm.twin.fake", "from rehabpm.kinematics import inverse_full\n") == []
    assert violations("rehabpm.kinematics.fake", "from rehabpm.kinematics._core import X\n") == []
    assert violations("rehabpm.components.pid", "from rehabpm.components._common import y\n") == []
    assert violations("rehabpm.run", "from rehabpm.components.recorder import WIDTH\n") == []
