"""What every command shares: output, expected errors, exit codes, robots, negative numbers.

Positional numbers may be negative (``rehabpm ik 0 0.635 -0.1 0``): click would
read ``-0.1`` as an option, so the commands that take numbers use
:class:`NumbersCommand`, which hands the parser the positional tokens behind
a ``--`` separator.

Expected failures print one line ``error: ...`` on stderr and exit with code
:data:`EXIT_ERROR` (:func:`errors_to_exit`).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table
from typer.core import TyperCommand

from rehabpm.geometry import Geometry, GeometryFileError, robot_file
from rehabpm.kinematics import KinematicsError
from rehabpm.paths import DEPLOYMENTS, bundled_names
from rehabpm.robot import Robot
from rehabpm.rt import DeploymentError, RunError

__all__ = [
    "DEFAULT_ROBOT",
    "DEPLOYMENT_ERRORS",
    "EXIT_ERROR",
    "EXIT_NOT_CONVERGED",
    "JsonOption",
    "NumbersCommand",
    "Pose",
    "RobotOption",
    "deployment_path",
    "errors_to_exit",
    "fixed",
    "load_robot",
    "load_robot_description",
    "named",
    "pose_option",
    "print_error",
    "print_json",
    "stderr",
    "stdout",
    "table",
]

DEFAULT_ROBOT = "paper"
EXIT_NOT_CONVERGED = 1
"""``fk`` did not converge; a run, a group or a fault case ended in a fault."""
EXIT_ERROR = 2
"""An expected failure: one ``error:`` line on stderr."""

DEPLOYMENT_ERRORS: tuple[type[Exception], ...] = (DeploymentError, RunError)
"""What loading or running a deployment raises on a bad file or a run that cannot start."""

stdout = Console(highlight=False)
stderr = Console(stderr=True, highlight=False)


# --------------------------------------------------------------------------- #
# Expected errors
# --------------------------------------------------------------------------- #


def print_error(text: str) -> None:
    """``error: <text>`` on stderr, on one line (a multi-line message is joined with "; ")."""
    one_line = "; ".join(part.strip() for part in text.splitlines() if part.strip())
    stderr.print(f"error: {one_line}", markup=False, highlight=False, soft_wrap=True)


@contextlib.contextmanager
def errors_to_exit(*also: type[BaseException]) -> Iterator[None]:
    """Turn the expected failures into ``error: <one line>`` on stderr and exit code 2.

    Those are the kinematics', a robot file's and the file system's errors, and
    the exception types ``also`` names (reported by their message; they take
    precedence, e.g. a ``DeploymentError`` that is also a ``ValueError``).
    """
    try:
        yield
    except (typer.Exit, typer.Abort):
        raise  # both are RuntimeErrors: not to be taken for one of ``also``
    except also as exc:
        print_error(str(exc))
        raise typer.Exit(EXIT_ERROR) from None
    except (KinematicsError, GeometryFileError, OSError) as exc:
        text = str(exc)
        if isinstance(exc, OSError) and exc.filename is not None:
            text = f"{exc.filename}: {exc.strerror or exc}"
        print_error(text)
        raise typer.Exit(EXIT_ERROR) from None


# --------------------------------------------------------------------------- #
# Output
# --------------------------------------------------------------------------- #


def print_json(payload: dict[str, object]) -> None:
    # typer.echo, not rich: the JSON must reach stdout byte for byte.
    typer.echo(json.dumps(payload, indent=2))


def named(values: Sequence[float], names: Sequence[str]) -> dict[str, float]:
    return {name: float(value) for name, value in zip(names, values, strict=True)}


def fixed(value: float, digits: int = 9) -> str:
    """``value`` with ``digits`` decimals, without the sign of a value that rounds to zero."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def table(title: str, *columns: str) -> Table:
    """A table titled on the left; the columns ``value`` and ``deg`` are right-aligned."""
    result = Table(title=title, title_justify="left", min_width=len(title))
    for column in columns:
        result.add_column(column, justify="right" if column in ("value", "deg") else "left")
    return result


# --------------------------------------------------------------------------- #
# Robots: --robot FILE or a bundled name
# --------------------------------------------------------------------------- #

RobotOption = Annotated[
    str | None,
    typer.Option(
        "--robot",
        metavar="FILE",
        help="Robot description (TOML) or a bundled robot's name, e.g. upv_lab_config1. "
        "Default: the paper's robot.",
        show_default=False,
    ),
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")]

Pose = tuple[float, float, float, float]
"""``x, z, pitch, yaw`` as an option's four values (m, rad)."""


def pose_option(name: str, help: str):
    """An option of four numbers ``X Z PITCH YAW``, e.g. ``--pose``; use with :data:`Pose`."""
    return typer.Option(name, metavar="X Z PITCH YAW", help=help, show_default=False)


def _bundled_robots() -> list[str]:
    try:
        folder = robot_file(DEFAULT_ROBOT).parent
    except GeometryFileError:
        return []
    return sorted(path.stem for path in folder.glob("*.toml"))


def _robot_path(robot: str | None) -> Path:
    if robot is None:
        return robot_file(DEFAULT_ROBOT)
    path = Path(robot)
    if not path.exists() and path.parent == Path(".") and path.suffix in ("", ".toml"):
        try:
            path = robot_file(robot)
        except GeometryFileError:
            raise GeometryFileError(
                f"{robot}: no such file, and no bundled robot of that name "
                f"(bundled: {', '.join(_bundled_robots()) or 'none found'})"
            ) from None
    return path


def deployment_path(value: Path | None) -> Path | None:
    """A ``DEPLOYMENT`` argument: a file, or the name of a bundled deployment (``paper_pid``,
    ``controllers/upv_5p_config1_labc``), so that an installed package runs its own."""
    if value is None or value.exists() or value.is_absolute() or value.suffix not in ("", ".toml"):
        return value
    bundled = (DEPLOYMENTS / value).with_suffix(".toml")
    if ".." not in value.parts and bundled.is_file():
        return bundled
    known = bundled_names(DEPLOYMENTS) + [
        f"controllers/{name}" for name in bundled_names(DEPLOYMENTS / "controllers")
    ]
    raise typer.BadParameter(
        f"{value}: no such file, and no bundled deployment of that name "
        f"(bundled: {', '.join(known)})"
    )


def load_robot(robot: str | None) -> tuple[Geometry, Path]:
    """The geometry named by ``--robot``: a file path, or the name of a bundled robot."""
    path = _robot_path(robot)
    return Geometry.load(path), path


def load_robot_description(robot: str | None) -> Robot:
    """The whole robot (bodies, drives, cards) named by ``--robot``."""
    return Robot.load(_robot_path(robot))


# --------------------------------------------------------------------------- #
# Negative positional numbers
# --------------------------------------------------------------------------- #

_NEGATIVE_NUMBER = re.compile(r"-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|-(inf|infinity|nan)", re.I)


def _positionals_last(params: Sequence[object], args: Sequence[str]) -> list[str]:
    """``args`` with the positional tokens moved behind ``--``, in their order.

    A token is an option if it starts with ``-`` and is not a negative number
    (``-0.1``, ``-1e-3``, ``-.5``); an option known to take values keeps its
    next ``nargs`` tokens, so ``--guess -0.1 0.6 0 0`` stays together (and
    ``--guess=-0.1 0.6 0 0``).
    Unknown options stay options, so click still reports them. Options are
    order-independent and positionals keep their order, so the meaning is
    unchanged.
    """
    arity: dict[str, int] = {}
    for param in params:
        if getattr(param, "param_type_name", None) != "option":
            continue
        takes = 0 if (getattr(param, "is_flag", False) or getattr(param, "count", False)) else 1
        for name in (*param.opts, *param.secondary_opts):
            arity[name] = takes * max(param.nargs, 1)
    options: list[str] = []
    positionals: list[str] = []
    tokens = iter(args)
    for token in tokens:
        if token == "--":
            positionals.extend(tokens)
            break
        name = token.split("=", 1)[0]
        is_option = token.startswith("-") and len(token) > 1
        if is_option and not (_NEGATIVE_NUMBER.fullmatch(token) and name not in arity):
            options.append(token)
            need = arity.get(name, 0) - (1 if "=" in token and name in arity else 0)
            values = list(itertools.islice(tokens, need))
            if len(values) < need:
                # Else the "--" added below would be taken as the missing value.
                total = arity[name]
                raise typer.BadParameter(
                    f"takes {total} values, got {total - need + len(values)}", param_hint=name
                )
            options.extend(values)
        else:
            positionals.append(token)
    return [*options, "--", *positionals] if positionals else options


class NumbersCommand(TyperCommand):
    """A command whose positional arguments are numbers, possibly negative (see the module doc).

    A value that is not a number is reported like the other expected errors
    (one ``error:`` line, exit code 2), not as a usage panel.
    """

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, _positionals_last(self.get_params(ctx), args))
        except typer.BadParameter as exc:
            print_error(f"{exc.format_message()} (see '{ctx.command_path} --help')")
            raise typer.Exit(EXIT_ERROR) from None
