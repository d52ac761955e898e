"""``rehabpm twin export | urdf | render``: the robot as files (MJCF, URDF) and as a picture."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from rehabpm.cli.format import (
    NumbersCommand,
    Pose,
    RobotOption,
    errors_to_exit,
    load_robot_description,
    pose_option,
    stdout,
)
from rehabpm.description.mjcf import build_mjcf
from rehabpm.description.urdf import build_urdf
from rehabpm.robot import Robot

__all__ = ["register", "render", "twin_export", "urdf"]

twin_app = typer.Typer(help="The digital twin (MuJoCo model of the robot).", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """``urdf`` and ``render`` on ``app``; ``twin export`` is in :data:`twin_app`."""
    app.command()(urdf)
    app.command(cls=NumbersCommand)(render)


def _write_description(out: Path, robot: str | None, build: Callable[[Robot], str]) -> Robot:
    """Write ``build`` of the robot named by ``--robot`` to ``out``; return the robot."""
    with errors_to_exit():
        description = load_robot_description(robot)
        text = build(description)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    return description


@twin_app.command("export")
def twin_export(
    out: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="Where to write the MJCF (XML).")
    ] = Path("robot.xml"),
    robot: RobotOption = None,
) -> None:
    """Write the twin's MuJoCo model (MJCF), e.g. to open in MuJoCo's viewer."""
    description = _write_description(out, robot, build_mjcf)
    stdout.print(f"wrote {out} (robot '{description.name}'; open with `python -m mujoco.viewer`)")


def urdf(
    out: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="Where to write the URDF.")
    ] = Path("robot.urdf"),
    robot: RobotOption = None,
) -> None:
    """Write the robot's URDF (the tree rviz2 draws from /tf; robots/*.urdf are these)."""
    description = _write_description(out, robot, build_urdf)
    stdout.print(f"wrote {out} (robot '{description.name}')")


def render(
    pose: Annotated[
        Pose | None,
        pose_option("--pose", "Platform pose (m, rad). Default: the robot's home pose."),
    ] = None,
    out: Annotated[Path, typer.Option("--out", metavar="FILE", help="PNG file to write.")] = Path(
        "robot.png"
    ),
    robot: RobotOption = None,
    width: Annotated[int, typer.Option(help="Image width, pixels (<= 1280).")] = 960,
    height: Annotated[int, typer.Option(help="Image height, pixels (<= 960).")] = 720,
) -> None:
    """Render the robot at a pose to a PNG, offscreen (MuJoCo with EGL or OSMesa)."""
    # MuJoCo: only when rendering.
    from rehabpm.twin import Twin
    from rehabpm.twin.render import RenderError, render_rgb, save_png

    with errors_to_exit(RenderError, ValueError):
        description = load_robot_description(robot)
        twin = Twin(description)
        twin.reset(description.geometry.home_pose if pose is None else np.array(pose))
        rgb = render_rgb(twin, width=width, height=height)
        save_png(rgb, out)
    stdout.print(f"wrote {out} ({width} x {height}, robot '{description.name}')")
