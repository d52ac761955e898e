"""``rehabpm ik | fk | workspace | demo``: the kinematics and the workspace of a robot."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.table import Table

from rehabpm.cli.format import (
    EXIT_NOT_CONVERGED,
    JsonOption,
    NumbersCommand,
    Pose,
    RobotOption,
    errors_to_exit,
    fixed,
    load_robot,
    named,
    pose_option,
    print_json,
    stdout,
    table,
)
from rehabpm.geometry import Geometry
from rehabpm.kinematics import (
    JOINT_NAMES,
    POSE_NAMES,
    POSE_UNITS,
    Status,
    forward,
    inverse,
    inverse_full,
)

if TYPE_CHECKING:  # matplotlib: only when plotting
    from rehabpm.reports.workspace_plot import WorkspaceSummary

__all__ = ["demo", "fk", "ik", "register", "workspace"]


def register(app: typer.Typer) -> None:
    app.command(cls=NumbersCommand)(ik)
    app.command(cls=NumbersCommand)(fk)
    app.command()(workspace)
    app.command()(demo)


# --------------------------------------------------------------------------- #
# Tables
# --------------------------------------------------------------------------- #


def _pose_table(title: str, pose: Sequence[float]) -> Table:
    result = table(title, "pose", "value", "unit", "deg")
    for name, value, unit in zip(POSE_NAMES, pose, POSE_UNITS, strict=True):
        degrees = fixed(math.degrees(value), 4) if unit == "rad" else ""
        result.add_row(name, fixed(value), unit, degrees)
    return result


def _q_table(title: str, q: Sequence[float]) -> Table:
    result = table(title, "joint", "value", "unit")
    for name, value in zip(JOINT_NAMES, q, strict=True):
        result.add_row(name, fixed(value), "m")
    return result


def _full_joints(geometry: Geometry, pose: np.ndarray) -> dict[str, float]:
    """Every joint coordinate by name: ``q11 .. q36`` (UPS limbs, table 1), ``q41 .. q44`` (RPU)."""
    joints = inverse_full(geometry, pose)
    by_name = {
        f"q{limb + 1}{j + 1}": float(joints.ups[limb, j]) for limb in range(3) for j in range(6)
    }
    by_name.update({f"q4{j + 1}": float(joints.rpu[j]) for j in range(4)})
    return by_name


def _joint_unit(name: str) -> str:
    return "m" if name in JOINT_NAMES else "rad"


def _full_table(title: str, joints: dict[str, float]) -> Table:
    result = table(title, "limb", "joint", "value", "unit")
    for name, value in joints.items():
        limb = name[1]
        kind = "RPU" if limb == "4" else "UPS"
        result.add_row(f"{limb} ({kind})", name, fixed(value), _joint_unit(name))
    return result


def _forward_payload(geometry: Geometry, q: np.ndarray, guess: np.ndarray | None) -> dict:
    result = forward(geometry, q, guess)
    return {
        "q": named(q, JOINT_NAMES),
        "guess": None if guess is None else named(guess, POSE_NAMES),
        "pose": named(result.pose, POSE_NAMES),
        "converged": bool(result.converged),
        "iterations": int(result.iterations),
        "residual_m": float(result.residual),
        "status": Status(int(result.status)).name,
    }


def _print_forward(robot: str, payload: dict) -> None:
    stdout.print(_pose_table(f"forward kinematics, robot '{robot}'", payload["pose"].values()))
    stdout.print(
        f"converged: {payload['converged']}   iterations: {payload['iterations']}   "
        f"residual: {payload['residual_m']:.3e} m   status: {payload['status']}",
        soft_wrap=True,
    )


def _print_workspace(summary: WorkspaceSummary) -> None:
    """What :func:`~rehabpm.reports.workspace_plot.plot_workspace` found, as a table."""
    result = table(f"workspace of robot '{summary.robot}'", "quantity", "value")
    result.add_row("reachable share, (a) x-z slice", f"{summary.reachable_fraction_x_z:.3f}")
    result.add_row(
        "reachable share, (b) yaw-pitch slice", f"{summary.reachable_fraction_yaw_pitch:.3f}"
    )
    result.add_row(
        "reachable share, (c) x-pitch slice", f"{summary.reachable_fraction_x_pitch:.3f}"
    )
    result.add_row(
        "det J sign changes in yaw (rad), pitch = 0",
        ", ".join(f"{v:+.4f}" for v in summary.yaw_crossings_rad) or "none",
    )
    result.add_row(
        "det J sign changes in pitch (rad), yaw = 0",
        ", ".join(f"{v:+.4f}" for v in summary.pitch_crossings_rad) or "none",
    )
    result.caption = (
        f"sign changes on lines through x = {summary.line_x_m:g} m, z = {summary.line_z_m:g} m"
    )
    result.caption_justify = "left"
    stdout.print(result)
    stdout.print(f"wrote {summary.path}")


# --------------------------------------------------------------------------- #
# Commands
# --------------------------------------------------------------------------- #


def ik(
    x: Annotated[float, typer.Argument(metavar="X", help="Platform centre x, m.")],
    z: Annotated[float, typer.Argument(metavar="Z", help="Platform centre z, m.")],
    pitch: Annotated[float, typer.Argument(metavar="PITCH", help="Pitch θ, rad.")],
    yaw: Annotated[float, typer.Argument(metavar="YAW", help="Yaw ψ, rad.")],
    robot: RobotOption = None,
    as_json: JsonOption = False,
    full: Annotated[
        bool, typer.Option("--full", help="Also print every passive joint coordinate.")
    ] = False,
) -> None:
    """Inverse kinematics: actuated lengths q (m) of the pose X Z PITCH YAW."""
    with errors_to_exit():
        pose = np.array([x, z, pitch, yaw])
        geometry, _ = load_robot(robot)
        q = inverse(geometry, pose)
        joints = _full_joints(geometry, pose) if full else None
    if as_json:
        payload: dict[str, object] = {
            "robot": geometry.name,
            "pose": named(pose, POSE_NAMES),
            "q": named(q, JOINT_NAMES),
        }
        if joints is not None:
            payload["joints"] = joints
        print_json(payload)
        return
    stdout.print(_q_table(f"inverse kinematics, robot '{geometry.name}'", q))
    if joints is not None:
        stdout.print(_full_table("every joint coordinate (tables 1 and 2)", joints))


def fk(
    q13: Annotated[float, typer.Argument(metavar="Q13", help="Length of UPS limb 1, m.")],
    q23: Annotated[float, typer.Argument(metavar="Q23", help="Length of UPS limb 2, m.")],
    q33: Annotated[float, typer.Argument(metavar="Q33", help="Length of UPS limb 3, m.")],
    q42: Annotated[float, typer.Argument(metavar="Q42", help="Length of the RPU limb, m.")],
    robot: RobotOption = None,
    guess: Annotated[
        Pose | None,
        pose_option(
            "--guess",
            "Start Newton-Raphson here (m, rad). Default: follow the home working mode.",
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Forward kinematics: the pose of the lengths Q13 Q23 Q33 Q42 (m); exit 1 if not converged."""
    with errors_to_exit():
        q = np.array([q13, q23, q33, q42])
        start = None if guess is None else np.array(guess)
        geometry, _ = load_robot(robot)
        payload = _forward_payload(geometry, q, start)
    if as_json:
        print_json({"robot": geometry.name, **payload})
    else:
        _print_forward(geometry.name, payload)
    if not payload["converged"]:
        raise typer.Exit(EXIT_NOT_CONVERGED)


def workspace(
    robot: RobotOption = None,
    out: Annotated[
        Path, typer.Option("--out", metavar="FILE.png", help="PNG file to write.")
    ] = Path("workspace.png"),
    resolution: Annotated[
        int | None,
        typer.Option(
            "--resolution",
            min=11,
            help="Samples per axis of each slice. Default: the report's (201).",
            show_default=False,
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Plot three workspace slices with the det J = 0 surfaces and print their summary."""
    from rehabpm.reports.workspace_plot import plot_workspace  # matplotlib: only when plotting

    with errors_to_exit():
        geometry, _ = load_robot(robot)
        options = {} if resolution is None else {"resolution": resolution}
        summary = plot_workspace(geometry, out, **options)
    if as_json:
        print_json(summary.to_dict())
    else:
        _print_workspace(summary)


def demo(
    robot: RobotOption = None,
    out: Annotated[
        Path, typer.Option("--out", metavar="DIR", help="Folder for the demo's files.")
    ] = Path("out/demo"),
) -> None:
    """IK and FK of the robot's home pose, and its workspace figure in DIR/workspace.png."""
    from rehabpm.reports.workspace_plot import plot_workspace  # matplotlib: only when plotting

    with errors_to_exit():
        geometry, path = load_robot(robot)
        home = geometry.home_pose
        q = inverse(geometry, home)
        payload = _forward_payload(geometry, q, None)
        out.mkdir(parents=True, exist_ok=True)
        summary = plot_workspace(geometry, out / "workspace.png")
    stdout.print(f"robot '{geometry.name}' from {path}")
    stdout.print(_pose_table("home pose", home))
    stdout.print(_q_table("inverse kinematics of the home pose", q))
    _print_forward(geometry.name, payload)
    error = np.max(np.abs(np.fromiter(payload["pose"].values(), float) - home))
    stdout.print(f"round trip IK -> FK: largest |pose - home| = {error:.3e} (m, rad)")
    _print_workspace(summary)
