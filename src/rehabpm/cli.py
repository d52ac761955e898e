"""Command line: ``rehabpm ik | fk | workspace | demo | twin export | render``.

Every command takes ``--robot``: a robot description file (TOML) or the name of
a bundled one (``paper``, ``upv_lab_config1``); the default is the paper's
robot. Units are SI: m for ``x``, ``z`` and the actuated coordinates
``q = (q13, q23, q33, q42)``, rad for ``pitch`` and ``yaw``.

Positional numbers may be negative (``rehabpm ik 0 0.635 -0.1 0``): click would
read ``-0.1`` as an option, so the commands that take numbers use
:class:`_NumbersCommand`, which hands the parser the positional tokens behind
a ``--`` separator.

Expected failures (an unreachable pose, a broken robot file, a value that is
not a number or not finite, a file that cannot be written) print one line ``error: ...`` on
stderr and exit with code 2; ``fk`` exits with 1 when Newton-Raphson does not
converge.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import re
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table
from typer.core import TyperCommand

from rehabpm.geometry import Geometry, GeometryFileError, robot_file
from rehabpm.kinematics import (
    JOINT_NAMES,
    POSE_NAMES,
    POSE_UNITS,
    KinematicsError,
    Status,
    forward,
    inverse,
    inverse_full,
)
from rehabpm.robot import Robot

__all__ = ["app"]

DEFAULT_ROBOT = "paper"
EXIT_NOT_CONVERGED = 1
EXIT_ERROR = 2


# --------------------------------------------------------------------------- #
# Parsing: negative positional numbers, numbers, robots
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


class _NumbersCommand(TyperCommand):
    """A command whose positional arguments are numbers, possibly negative (see the module doc).

    A value that is not a number is reported like the other expected errors
    (one ``error:`` line, exit code 2), not as a usage panel.
    """

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        try:
            return super().parse_args(ctx, _positionals_last(self.get_params(ctx), args))
        except typer.BadParameter as exc:
            _print_error(f"{exc.format_message()} (see '{ctx.command_path} --help')")
            raise typer.Exit(EXIT_ERROR) from None


def _bundled_robots() -> list[str]:
    try:
        folder = robot_file(DEFAULT_ROBOT).parent
    except GeometryFileError:
        return []
    return sorted(path.stem for path in folder.glob("*.toml"))


def _load_robot(robot: str | None) -> tuple[Geometry, Path]:
    """The geometry named by ``--robot``: a file path, or the name of a bundled robot."""
    path = _robot_path(robot)
    return Geometry.load(path), path


def _load_robot_description(robot: str | None) -> Robot:
    """The whole robot (bodies, drives, cards) named by ``--robot``."""
    return Robot.load(_robot_path(robot))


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


@contextlib.contextmanager
def _errors_to_exit() -> Iterator[None]:
    """Turn the expected failures into ``error: <one line>`` on stderr and exit code 2."""
    try:
        yield
    except (KinematicsError, GeometryFileError, OSError) as exc:
        text = str(exc)
        if isinstance(exc, OSError) and exc.filename is not None:
            text = f"{exc.filename}: {exc.strerror or exc}"
        _print_error(text)
        raise typer.Exit(EXIT_ERROR) from None


def _print_error(text: str) -> None:
    """``error: <text>`` on stderr, on one line (a multi-line message is joined with "; ")."""
    one_line = "; ".join(part.strip() for part in text.splitlines() if part.strip())
    _stderr.print(f"error: {one_line}", markup=False, highlight=False, soft_wrap=True)


# --------------------------------------------------------------------------- #
# Output
# --------------------------------------------------------------------------- #

_stdout = Console(highlight=False)
_stderr = Console(stderr=True, highlight=False)


def _print_json(payload: dict[str, object]) -> None:
    # typer.echo, not rich: the JSON must reach stdout byte for byte.
    typer.echo(json.dumps(payload, indent=2))


def _named(values: Sequence[float], names: Sequence[str]) -> dict[str, float]:
    return {name: float(value) for name, value in zip(names, values, strict=True)}


def _fixed(value: float, digits: int = 9) -> str:
    """``value`` with ``digits`` decimals, without the sign of a value that rounds to zero."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def _table(title: str, *columns: str) -> Table:
    table = Table(title=title, title_justify="left", min_width=len(title))
    for column in columns:
        table.add_column(column, justify="right" if column in ("value", "deg") else "left")
    return table


def _pose_table(title: str, pose: Sequence[float]) -> Table:
    table = _table(title, "pose", "value", "unit", "deg")
    for name, value, unit in zip(POSE_NAMES, pose, POSE_UNITS, strict=True):
        degrees = _fixed(math.degrees(value), 4) if unit == "rad" else ""
        table.add_row(name, _fixed(value), unit, degrees)
    return table


def _q_table(title: str, q: Sequence[float]) -> Table:
    table = _table(title, "joint", "value", "unit")
    for name, value in zip(JOINT_NAMES, q, strict=True):
        table.add_row(name, _fixed(value), "m")
    return table


def _full_joints(geometry: Geometry, pose: np.ndarray) -> dict[str, float]:
    """Every joint coordinate by name: ``q11 .. q36`` (UPS limbs, table 1), ``q41 .. q44`` (RPU)."""
    joints = inverse_full(geometry, pose)
    named = {
        f"q{limb + 1}{j + 1}": float(joints.ups[limb, j]) for limb in range(3) for j in range(6)
    }
    named.update({f"q4{j + 1}": float(joints.rpu[j]) for j in range(4)})
    return named


def _joint_unit(name: str) -> str:
    return "m" if name in JOINT_NAMES else "rad"


def _full_table(title: str, joints: dict[str, float]) -> Table:
    table = _table(title, "limb", "joint", "value", "unit")
    for name, value in joints.items():
        limb = name[1]
        kind = "RPU" if limb == "4" else "UPS"
        table.add_row(f"{limb} ({kind})", name, _fixed(value), _joint_unit(name))
    return table


def _forward_payload(geometry: Geometry, q: np.ndarray, guess: np.ndarray | None) -> dict:
    result = forward(geometry, q, guess)
    return {
        "q": _named(q, JOINT_NAMES),
        "guess": None if guess is None else _named(guess, POSE_NAMES),
        "pose": _named(result.pose, POSE_NAMES),
        "converged": bool(result.converged),
        "iterations": int(result.iterations),
        "residual_m": float(result.residual),
        "status": Status(int(result.status)).name,
    }


def _print_forward(robot: str, payload: dict) -> None:
    _stdout.print(_pose_table(f"forward kinematics, robot '{robot}'", payload["pose"].values()))
    _stdout.print(
        f"converged: {payload['converged']}   iterations: {payload['iterations']}   "
        f"residual: {payload['residual_m']:.3e} m   status: {payload['status']}",
        soft_wrap=True,
    )


# --------------------------------------------------------------------------- #
# Commands
# --------------------------------------------------------------------------- #

app = typer.Typer(
    name="rehabpm",
    help="Kinematics, workspace and digital twin of the 3UPS+RPU rehabilitation manipulator "
    "(SI units).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)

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


@app.command(cls=_NumbersCommand)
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
    with _errors_to_exit():
        pose = np.array([x, z, pitch, yaw])
        geometry, _ = _load_robot(robot)
        q = inverse(geometry, pose)
        joints = _full_joints(geometry, pose) if full else None
    if as_json:
        payload: dict[str, object] = {
            "robot": geometry.name,
            "pose": _named(pose, POSE_NAMES),
            "q": _named(q, JOINT_NAMES),
        }
        if joints is not None:
            payload["joints"] = joints
        _print_json(payload)
        return
    _stdout.print(_q_table(f"inverse kinematics, robot '{geometry.name}'", q))
    if joints is not None:
        _stdout.print(_full_table("every joint coordinate (tables 1 and 2)", joints))


@app.command(cls=_NumbersCommand)
def fk(
    q13: Annotated[float, typer.Argument(metavar="Q13", help="Length of UPS limb 1, m.")],
    q23: Annotated[float, typer.Argument(metavar="Q23", help="Length of UPS limb 2, m.")],
    q33: Annotated[float, typer.Argument(metavar="Q33", help="Length of UPS limb 3, m.")],
    q42: Annotated[float, typer.Argument(metavar="Q42", help="Length of the RPU limb, m.")],
    robot: RobotOption = None,
    guess: Annotated[
        tuple[float, float, float, float] | None,
        typer.Option(
            "--guess",
            metavar="X Z PITCH YAW",
            help="Start Newton-Raphson here (m, rad). Default: follow the home working mode.",
            show_default=False,
        ),
    ] = None,
    as_json: JsonOption = False,
) -> None:
    """Forward kinematics: the pose of the lengths Q13 Q23 Q33 Q42 (m); exit 1 if not converged."""
    with _errors_to_exit():
        q = np.array([q13, q23, q33, q42])
        start = None if guess is None else np.array(guess)
        geometry, _ = _load_robot(robot)
        payload = _forward_payload(geometry, q, start)
    if as_json:
        _print_json({"robot": geometry.name, **payload})
    else:
        _print_forward(geometry.name, payload)
    if not payload["converged"]:
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _print_summary(summary) -> None:
    table = _table(f"workspace of robot '{summary.robot}'", "quantity", "value")
    table.add_row("reachable share, (a) x-z slice", f"{summary.reachable_fraction_x_z:.3f}")
    table.add_row(
        "reachable share, (b) yaw-pitch slice", f"{summary.reachable_fraction_yaw_pitch:.3f}"
    )
    table.add_row("reachable share, (c) x-pitch slice", f"{summary.reachable_fraction_x_pitch:.3f}")
    table.add_row(
        "det J sign changes in yaw (rad), pitch = 0",
        ", ".join(f"{v:+.4f}" for v in summary.yaw_crossings_rad) or "none",
    )
    table.add_row(
        "det J sign changes in pitch (rad), yaw = 0",
        ", ".join(f"{v:+.4f}" for v in summary.pitch_crossings_rad) or "none",
    )
    table.caption = (
        f"sign changes on lines through x = {summary.line_x_m:g} m, z = {summary.line_z_m:g} m"
    )
    table.caption_justify = "left"
    _stdout.print(table)
    _stdout.print(f"wrote {summary.path}")


@app.command()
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
    from rehabpm.reports.workspace_plot import plot_workspace  # matplotlib: only when needed

    with _errors_to_exit():
        geometry, _ = _load_robot(robot)
        options = {} if resolution is None else {"resolution": resolution}
        summary = plot_workspace(geometry, out, **options)
    if as_json:
        _print_json(summary.to_dict())
    else:
        _print_summary(summary)


@app.command()
def demo(
    robot: RobotOption = None,
    out: Annotated[
        Path, typer.Option("--out", metavar="DIR", help="Folder for the demo's files.")
    ] = Path("out/demo"),
) -> None:
    """IK and FK of the robot's home pose, and its workspace figure in DIR/workspace.png."""
    from rehabpm.reports.workspace_plot import plot_workspace

    with _errors_to_exit():
        geometry, path = _load_robot(robot)
        home = geometry.home_pose
        q = inverse(geometry, home)
        payload = _forward_payload(geometry, q, None)
        out.mkdir(parents=True, exist_ok=True)
        summary = plot_workspace(geometry, out / "workspace.png")
    _stdout.print(f"robot '{geometry.name}' from {path}")
    _stdout.print(_pose_table("home pose", home))
    _stdout.print(_q_table("inverse kinematics of the home pose", q))
    _print_forward(geometry.name, payload)
    error = np.max(np.abs(np.fromiter(payload["pose"].values(), float) - home))
    _stdout.print(f"round trip IK -> FK: largest |pose - home| = {error:.3e} (m, rad)")
    _print_summary(summary)


# --------------------------------------------------------------------------- #
# The digital twin
# --------------------------------------------------------------------------- #

twin_app = typer.Typer(help="The digital twin (MuJoCo model of the robot).", no_args_is_help=True)
app.add_typer(twin_app, name="twin")


@twin_app.command("export")
def twin_export(
    out: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="Where to write the MJCF (XML).")
    ] = Path("robot.xml"),
    robot: RobotOption = None,
) -> None:
    """Write the twin's MuJoCo model (MJCF), e.g. to open in MuJoCo's viewer."""
    from rehabpm.twin import build_mjcf

    with _errors_to_exit():
        description = _load_robot_description(robot)
        text = build_mjcf(description)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    _stdout.print(f"wrote {out} (robot '{description.name}'; open with `python -m mujoco.viewer`)")


@app.command()
def urdf(
    out: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="Where to write the URDF.")
    ] = Path("robot.urdf"),
    robot: RobotOption = None,
) -> None:
    """Write the robot's URDF (the tree rviz2 draws from /tf; robots/*.urdf are these)."""
    from rehabpm.description.urdf import build_urdf

    with _errors_to_exit():
        description = _load_robot_description(robot)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(build_urdf(description), encoding="utf-8")
    _stdout.print(f"wrote {out} (robot '{description.name}')")


@app.command(cls=_NumbersCommand)
def render(
    pose: Annotated[
        tuple[float, float, float, float] | None,
        typer.Option(
            "--pose",
            metavar="X Z PITCH YAW",
            help="Platform pose (m, rad). Default: the robot's home pose.",
            show_default=False,
        ),
    ] = None,
    out: Annotated[Path, typer.Option("--out", metavar="FILE", help="PNG file to write.")] = Path(
        "robot.png"
    ),
    robot: RobotOption = None,
    width: Annotated[int, typer.Option(help="Image width, pixels (<= 1280).")] = 960,
    height: Annotated[int, typer.Option(help="Image height, pixels (<= 960).")] = 720,
) -> None:
    """Render the robot at a pose to a PNG, offscreen (MuJoCo with EGL or OSMesa)."""
    from rehabpm.twin import Twin
    from rehabpm.twin.render import RenderError, render_rgb, save_png

    with _errors_to_exit():
        description = _load_robot_description(robot)
        twin = Twin(description)
        twin.reset(description.geometry.home_pose if pose is None else np.array(pose))
        try:
            rgb = render_rgb(twin, width=width, height=height)
        except (RenderError, ValueError) as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
        save_png(rgb, out)
    _stdout.print(f"wrote {out} ({width} x {height}, robot '{description.name}')")


# --------------------------------------------------------------------------- #
# Deployments: run and inspect
# --------------------------------------------------------------------------- #


def _deployment_errors():
    from rehabpm.rt import DeploymentError, RunError

    return (DeploymentError, RunError)


@app.command()
def run(
    deployment: Annotated[
        Path, typer.Argument(metavar="DEPLOYMENT", help="Deployment file (TOML).")
    ],
    duration: Annotated[
        float, typer.Option("--duration", help="Run time, s (simulated or wall).")
    ] = 20.0,
    out: Annotated[
        Path | None,
        typer.Option("--out", metavar="DIR", help="Write summary.json and trace.npz here."),
    ] = None,
    realtime: Annotated[
        bool | None,
        typer.Option(
            "--realtime/--lockstep", help="Wall clock or simulated clock. Default: the file's."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the twin's optional noise.")] = 0,
    ros2: Annotated[
        bool,
        typer.Option(
            "--ros2", help="Publish on ROS 2 over DDS (docs/ros2.md); implies --realtime."
        ),
    ] = False,
    ros2_rate: Annotated[
        float, typer.Option("--ros2-rate", metavar="HZ", help="Publishing rate of the state.")
    ] = 50.0,
    domain_id: Annotated[
        int | None,
        typer.Option("--domain-id", help="DDS domain. Default: ROS_DOMAIN_ID, else 0."),
    ] = None,
    interface: Annotated[
        str,
        typer.Option(
            "--interface",
            help="Network interface for DDS. Default 'lo': this host only. Another one "
            "leaves loopback.",
        ),
    ] = "lo",
    peers: Annotated[
        list[str] | None,
        typer.Option("--peer", help="A unicast discovery peer (repeat). Default: 127.0.0.1."),
    ] = None,
    multicast: Annotated[
        bool, typer.Option("--multicast", help="Allow DDS multicast (off by default).")
    ] = False,
) -> None:
    """Run a deployment on the digital twin and summarise tracking and cycle statistics."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from rehabpm.run import load_deployment, robot_of, run_deployment

    errors = _deployment_errors()
    with _errors_to_exit():
        attachments = []
        source = deployment
        try:
            if _is_distributed(deployment):
                _launch_distributed(deployment, duration, out)
                return
            if ros2:
                from rehabpm.ros2.bridge import Ros2Bridge, Ros2Options
                from rehabpm.ros2.dds import NetworkOptions

                if realtime is False:
                    raise ValueError("--ros2 runs on the wall clock: it cannot be --lockstep")
                realtime = True
                source = load_deployment(deployment)
                network = NetworkOptions(
                    domain_id=domain_id, interface=interface, multicast=multicast,
                    peers=tuple(peers) if peers else ("127.0.0.1",),
                )  # fmt: skip
                network.resolved_domain()
                attachments.append(
                    Ros2Bridge(source, robot_of(source), Ros2Options(rate_hz=ros2_rate,
                                                                     network=network))
                )  # fmt: skip
            with Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                console=_stderr,
                transient=True,
                # No refresh thread of its own: the executor's waiting thread draws it,
                # as a helper of the loop (rt.realtime.helper_setup).
                auto_refresh=False,
            ) as bar:
                task = bar.add_task(f"running {deployment.name}", total=duration, info="")

                def progress(stats, now_s: float) -> None:
                    bar.update(
                        task,
                        completed=now_s,
                        info=(
                            f"{stats.cycles} cycles, "
                            f"compute {stats.last_compute_ns / 1e3:6.1f} µs, "
                            f"max {stats.max_compute_ns / 1e3:6.1f} µs, overruns {stats.overruns}"
                        ),
                        refresh=True,
                    )

                result = run_deployment(
                    source,
                    duration_s=duration,
                    realtime=realtime,
                    out_dir=out,
                    seed=seed,
                    progress=progress,
                    attachments=attachments,
                )
        except errors as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
        except ValueError as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
    _print_run_summary(result.summary, out)
    if result.summary["status"] == "fault":
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _is_distributed(path: Path) -> bool:
    import tomllib

    try:
        return "distributed" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False  # the loader reports what is wrong with the file


def _launch_distributed(deployment: Path, duration: float, out: Path | None) -> None:
    import tempfile

    from rehabpm.experiments.distributed import launch

    out_dir = out or Path(tempfile.mkdtemp(prefix="rehabpm_distributed_"))
    _stderr.print(f"starting every group of {deployment} on this host; logs in {out_dir}")
    result = launch(deployment, duration_s=duration, out_dir=out_dir)
    failed = False
    for group, summary in result["summaries"].items():
        code = result["exit_codes"][group]
        if summary is None:
            _print_error(f"group {group!r} ended with code {code} and no summary; log:")
            _stderr.print(result["logs"][group][-3000:])
            failed = True
            continue
        _stdout.print(f"[bold]group {group}[/bold] (exit code {code})")
        _print_run_summary(summary, out_dir / group)
        failed = failed or summary["status"] == "fault"
    if failed:
        raise typer.Exit(EXIT_NOT_CONVERGED)


@app.command()
def node(
    deployment: Annotated[
        Path, typer.Argument(metavar="DEPLOYMENT", help="A deployment with [distributed] groups.")
    ],
    group: Annotated[str, typer.Option("--group", help="Which group to run in this process.")],
    duration: Annotated[float, typer.Option("--duration", help="Run time, s (wall).")] = 20.0,
    out: Annotated[
        Path | None, typer.Option("--out", metavar="DIR", help="Write summary.json here.")
    ] = None,
    domain_id: Annotated[
        int | None,
        typer.Option("--domain-id", help="DDS domain. Default: ROS_DOMAIN_ID, else 0."),
    ] = None,
    interface: Annotated[
        str, typer.Option("--interface", help="Network interface (default 'lo': this host).")
    ] = "lo",
    peers: Annotated[
        list[str] | None, typer.Option("--peer", help="A unicast discovery peer (repeat).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the twin's optional noise.")] = 0,
    session: Annotated[
        str,
        typer.Option(
            "--session", help="Run id shared by every group of one run (separates their topics)."
        ),
    ] = "",
) -> None:
    """Run one group of a distributed deployment; the others run in their own processes."""
    from rehabpm.experiments.distributed import run_node
    from rehabpm.ros2.dds import NetworkOptions

    errors = _deployment_errors()
    with _errors_to_exit():
        try:
            network = NetworkOptions(
                domain_id=domain_id, interface=interface,
                peers=tuple(peers) if peers else ("127.0.0.1",),
            )  # fmt: skip
            result = run_node(
                deployment, group, duration_s=duration, out_dir=out, network=network, seed=seed,
                session=session,
            )  # fmt: skip
        except (*errors, ValueError, RuntimeError) as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
    _print_run_summary(result.summary, out)
    if result.summary["status"] == "fault":
        raise typer.Exit(EXIT_NOT_CONVERGED)


def _print_run_summary(summary: dict, out: Path | None) -> None:
    executor = summary["executor"]
    _stdout.print(
        f"deployment '{summary['deployment']}': {summary['status']}"
        + (f" ({summary['fault']})" if summary["fault"] else "")
        + f", {executor['kind']} executor at {1 / executor['period_s']:.0f} Hz, "
        f"{summary['duration_s']:.3f} s in {summary['wall_s']:.3f} s wall "
        f"(real-time factor {summary['realtime_factor']:.1f})"
    )
    tracking = summary.get("tracking")
    if tracking:
        table = _table(
            "tracking error, measured - reference (m)", "joint", "mean", "rms", "max |.|"
        )
        for i, joint in enumerate(tracking["joints"]):
            table.add_row(
                joint,
                *(
                    f"{tracking[k][i]: .3e}"
                    for k in ("mean_error_m", "rms_error_m", "max_abs_error_m")
                ),
            )
        _stdout.print(table)
    cycle = summary["cycle"]
    table = _table("cycle statistics (µs)", "quantity", "median", "p99", "max")
    table.add_row("compute", *(f"{cycle['compute_us'][k]:.1f}" for k in ("median", "p99", "max")))
    if cycle["wakeup_latency_us"]:
        table.add_row(
            "wake-up latency",
            *(f"{cycle['wakeup_latency_us'][k]:.1f}" for k in ("median", "p99", "max")),
        )
    for name, stats in cycle["components_us"].items():
        table.add_row(f"  {name}", *(f"{stats[k]:.1f}" for k in ("median", "p99", "max")))
    table.add_row("overruns", str(cycle["overruns"]), "", "")
    _stdout.print(table)
    bridge = summary.get("ros2")
    if bridge:
        commands = bridge["commands"]
        _stdout.print(
            f"ROS 2 on domain {bridge['network']['domain_id']} "
            f"({'loopback only' if bridge['network']['loopback_only'] else 'network'}): "
            f"{bridge['published']['/joint_states']} joint states "
            f"({bridge['joint_states_rate_hz']:.1f} Hz of {bridge['rate_hz']:.0f}), "
            f"{bridge['rows_dropped']} rows dropped; commands {commands['accepted']} accepted, "
            f"{commands['refused']} refused" + (f" ({bridge['error']})" if bridge["error"] else "")
        )
    if executor.get("realtime"):
        for key, value in executor["realtime"].items():
            _stdout.print(f"  {key}: {'yes' if value['taken'] else 'no'} ({value['detail']})")
    if out is not None:
        _stdout.print(f"wrote {out / 'summary.json'} and {out / 'trace.npz'}")


@app.command()
def inspect(
    deployment: Annotated[
        Path, typer.Argument(metavar="DEPLOYMENT", help="Deployment file (TOML).")
    ],
    dot: Annotated[bool, typer.Option("--dot", help="Print a Graphviz diagram instead.")] = False,
) -> None:
    """Components, ports with units, connections and execution order of a deployment."""
    from rehabpm.run import load_deployment

    with _errors_to_exit():
        try:
            loaded = load_deployment(deployment)
        except _deployment_errors() as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
        graph = loaded.build()
    if dot:
        typer.echo(_dot(loaded, graph))
        return
    activity = loaded.activity
    _stdout.print(
        f"deployment '{loaded.name}': {activity.executor} executor, period {activity.period_s} s"
        + (f", priority {activity.priority}" if activity.priority else "")
        + (f", cpu {activity.cpu}" if activity.cpu is not None else "")
        + f", overruns: {activity.overrun_policy}"
    )
    table = _table("components in execution order", "#", "name", "type", "inputs", "outputs")
    for i, c in enumerate(graph.order):
        table.add_row(
            str(i + 1),
            c.name,
            type(c).__name__,
            "\n".join(p.spec.describe() for p in c.input_ports.values()) or "-",
            "\n".join(p.spec.describe() for p in c.output_ports.values()) or "-",
        )
    _stdout.print(table)
    table = _table("connections", "from", "to", "kind")
    for spec in graph.connections:
        kind = f"buffer[{spec.size}]" if spec.kind == "buffer" else "latest"
        table.add_row(spec.source, spec.target, kind + (" delayed" if spec.delayed else ""))
    _stdout.print(table)
    _stdout.print("execution order: " + " -> ".join(c.name for c in graph.order), soft_wrap=True)


def _dot(deployment, graph) -> str:
    lines = [f'digraph "{deployment.name}" {{', "  rankdir=LR;", "  node [shape=record];"]
    for c in graph.order:
        ins = "|".join(f"<{p}>{p}" for p in c.input_ports) or " "
        outs = "|".join(f"<{p}>{p}" for p in c.output_ports) or " "
        lines.append(
            f'  {c.name} [label="{{{{{ins}}}|{c.name}\\n{type(c).__name__}|{{{outs}}}}}"];'
        )
    for spec in graph.connections:
        (a, pa), (b, pb) = spec.source.split("."), spec.target.split(".")
        unit = graph.by_name[a].output_ports[pa].spec.unit
        style = ", style=dashed" if spec.delayed else ""
        lines.append(f'  {a}:{pa} -> {b}:{pb} [label="{unit}"{style}];')
    lines.append("}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- #
# The paper's experiment, reports, recovery of recordings
# --------------------------------------------------------------------------- #

experiment_app = typer.Typer(help="The paper's experiments on the twin.", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")


def _print_table3(results: dict) -> None:
    table = _table(
        "Table 3: mean joint error (m), measured - reference",
        "movement",
        "joint",
        "this run",
        "paper",
        "rms",
        "max |e|",
    )
    for name, m in results.items():
        for i, joint in enumerate(m["joints"]):
            table.add_row(
                name,
                joint,
                f"{m['mean_error_m'][i]: .3e}",
                f"{m['paper']['mean_error_m'][i]: .3e}",
                f"{m['rms_error_m'][i]:.3e}",
                f"{m['max_abs_error_m'][i]:.3e}",
            )
    _stdout.print(table)
    table = _table(
        "phase offset (ms), shift registration",
        "movement",
        "per joint",
        "mean ± std",
        "per cycle",
        "paper",
    )
    for name, m in results.items():
        p = m["phase_offset_s"]
        c = p.get("per_cycle")
        paper = m["paper"]["phase_offset_s"]
        table.add_row(
            name,
            ", ".join(f"{v * 1e3:.1f}" for v in p["per_joint"]),
            f"{p['mean'] * 1e3:.1f} ± {p['std'] * 1e3:.1f}",
            f"{c['mean'] * 1e3:.1f} ± {c['std'] * 1e3:.1f} ({c['cycles']} cycles)" if c else "-",
            f"{paper['mean'] * 1e3:.1f} ± {paper['std'] * 1e3:.1f}",
        )
    _stdout.print(table)


@experiment_app.command("paper")
def experiment_paper(
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Output folder.")] = Path(
        "runs/paper"
    ),
    deployment: Annotated[
        Path | None, typer.Option("--deployment", metavar="FILE", help="Default: paper_pid.toml.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the twin's optional noise.")] = 0,
) -> None:
    """Both of the paper's movements on the twin: recordings, metrics, figures, report.html."""
    import time

    from rehabpm.experiments.paper import PAPER_PID, run_paper_experiment

    start = time.perf_counter()
    with _errors_to_exit():
        try:
            results = run_paper_experiment(out, deployment=deployment or PAPER_PID, seed=seed)
        except (*_deployment_errors(), ValueError) as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
    _print_table3(results)
    _stdout.print(
        f"wrote {out}/report.html and, per movement, recording/, metrics.json, figures "
        f"({time.perf_counter() - start:.1f} s)"
    )


@app.command()
def report(
    recording: Annotated[
        Path,
        typer.Argument(
            metavar="RECORDING", help="A recording folder, a run folder or a .mcap file."
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", metavar="DIR", help="Where to write (default: beside it)."),
    ] = None,
) -> None:
    """Recompute metrics.json and the figures from any recording."""
    from rehabpm.experiments.paper import load_recording, metrics_from_recording
    from rehabpm.reports.experiment import write_figures

    with _errors_to_exit():
        folder = recording.parent if recording.suffix == ".mcap" else recording
        if (folder / "recording").is_dir():
            folder = folder / "recording"
        target = out or folder.parent
        experiment = folder.parent / "experiment.json"
        extra = {}
        if experiment.is_file():
            info = json.loads(experiment.read_text())
            extra = {
                "steady_interval_s": tuple(info["steady_interval_s"]),
                "period_s": info["cycle_period_s"],
            }
        try:
            metrics = metrics_from_recording(folder, **extra)
            figures = write_figures(load_recording(folder), target, title=folder.parent.name)
        except ValueError as exc:
            _print_error(str(exc))
            raise typer.Exit(EXIT_ERROR) from None
        target.mkdir(parents=True, exist_ok=True)
        (target / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    _stdout.print(f"wrote {target / 'metrics.json'} and {len(figures)} figures")


@app.command()
def recover(
    run_dir: Annotated[
        Path, typer.Argument(metavar="RUN_DIR", help="A run folder or its recording/.")
    ],
) -> None:
    """Rebuild complete recording files from what a killed run flushed."""
    from rehabpm.recording.mcap import recover as recover_bag

    with _errors_to_exit():
        folder = run_dir / "recording" if (run_dir / "recording").is_dir() else run_dir
        report_ = recover_bag(folder)
    _stdout.print(f"recovered {folder}: {json.dumps(report_, default=str)}")


@app.command()
def faults(
    out: Annotated[Path, typer.Option("--out", metavar="DIR", help="Output folder.")] = Path(
        "runs/faults"
    ),
    fast: Annotated[bool, typer.Option("--fast", help="Only the quick cases.")] = False,
    case: Annotated[
        list[str] | None, typer.Option("--case", help="Run only this case (repeatable).")
    ] = None,
) -> None:
    """The fault-injection campaign on the twin: DIR/faults.json and a table."""
    from rehabpm.experiments.faults import run_campaign

    with _errors_to_exit():
        results = run_campaign(
            out, only_fast=fast, ids=case, progress=lambda name: _stderr.print(f"case {name} ...")
        )
    table = _table(
        "fault-injection campaign",
        "case",
        "reaction",
        "detected after",
        "overshoot",
        "brakes",
        "DAC",
        "passed",
    )
    for r in results:
        detected = "-" if r["detected_after_s"] is None else f"{r['detected_after_s'] * 1e3:.1f} ms"
        table.add_row(
            r["id"],
            r["reaction"],
            detected,
            f"{r['max_overshoot_m'] * 1e3:.2f} mm",
            "on" if r["final_brakes_engaged"] else "off",
            f"{max(abs(v) for v in r['final_dac_volts']):.3f} V",
            "yes" if r["passed"] else "NO",
        )
    _stdout.print(table)
    passed = sum(r["passed"] for r in results)
    _stdout.print(f"{passed} of {len(results)} cases passed; wrote {out / 'faults.json'}")
    if passed != len(results):
        raise typer.Exit(EXIT_NOT_CONVERGED)


if __name__ == "__main__":
    app()
