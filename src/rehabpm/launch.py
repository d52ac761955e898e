"""What joins a run of a deployment, decided from its sections and the caller's options.

``rehabpm run`` is these functions and :func:`~rehabpm.run.run_deployment`::

    if is_distributed(path):                      # a [distributed] section
        outcome = launch_distributed(path, duration_s=20.0)   # every group, one process each
    else:
        plan = plan_run(path, ros2=True, network=network_options(interface="lo"))
        run = run_deployment(plan.deployment, duration_s=20.0, realtime=plan.realtime,
                             attachments=plan.attachments)

- :func:`plan_run` loads the deployment, chooses the executor (the ROS 2
  bridge needs the wall clock) and builds its :func:`attachments_for`.
- :func:`attachments_for`: the :class:`~rehabpm.ros2.bridge.Ros2Bridge` when
  asked for (docs/ros2.md); a distributed group's transport is attached by
  :func:`~rehabpm.experiments.distributed.run_node` (``rehabpm node``).
- :func:`network_options`: the one place the DDS network options of a run or
  a node are made (loopback only and multicast off unless asked otherwise).
- :func:`launch_distributed` starts every group of a distributed deployment
  on this host and reads back their summaries as
  :class:`~rehabpm.summary.RunSummary`.
"""

from __future__ import annotations

import tempfile
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from rehabpm.experiments.distributed import launch
from rehabpm.ros2.dds import NetworkOptions
from rehabpm.rt import Deployment
from rehabpm.run import Attachment, load_deployment, robot_of
from rehabpm.summary import RunSummary

__all__ = [
    "DistributedRun",
    "GroupOutcome",
    "RunPlan",
    "attachments_for",
    "is_distributed",
    "launch_distributed",
    "network_options",
    "plan_run",
]


def network_options(
    *,
    domain_id: int | None = None,
    interface: str = "lo",
    peers: Sequence[str] | None = None,
    multicast: bool = False,
) -> NetworkOptions:
    """The DDS network of a run or a node; ``peers`` empty or ``None``: this host only."""
    return NetworkOptions.from_dict(
        {"domain_id": domain_id, "interface": interface, "multicast": multicast,
         "peers": peers or None}
    )  # fmt: skip


def attachments_for(
    deployment: Deployment,
    *,
    ros2: bool = False,
    ros2_rate_hz: float | None = None,
    network: NetworkOptions | None = None,
) -> list[Attachment]:
    """What joins a run of ``deployment`` from outside the loop.

    ``ros2``: the ROS 2 bridge, publishing at ``ros2_rate_hz`` (default:
    ``Ros2Options``'s) on ``network`` (default: loopback only). The network is
    checked (its DDS domain) before the bridge is made: the bridge holds shared
    memory from then on, which :func:`~rehabpm.run.run_deployment` releases
    however the run ends.

    Raises ``NetworkError`` (a ``ValueError``) on a domain out of range and
    ``ValueError`` on a bad rate.
    """
    attachments: list[Attachment] = []
    if ros2:
        # cyclonedds: only for a run that speaks ROS 2.
        from rehabpm.ros2.bridge import Ros2Bridge, Ros2Options

        network = network or NetworkOptions()
        network.resolved_domain()
        rate = {} if ros2_rate_hz is None else {"rate_hz": ros2_rate_hz}
        options = Ros2Options(network=network, **rate)
        attachments.append(Ros2Bridge(deployment, robot_of(deployment), options))
    return attachments


@dataclass(frozen=True)
class RunPlan:
    """What :func:`~rehabpm.run.run_deployment` is called with."""

    deployment: Deployment
    realtime: bool | None
    """The executor: wall clock (``True``), simulated (``False``) or the file's (``None``)."""
    attachments: tuple[Attachment, ...]


def plan_run(
    path: str | Path | Deployment,
    *,
    realtime: bool | None = None,
    ros2: bool = False,
    ros2_rate_hz: float | None = None,
    network: NetworkOptions | None = None,
) -> RunPlan:
    """Load ``path`` (unless it is loaded already) and decide how it runs.

    ``ros2`` implies the wall clock: with ``realtime=False`` it is refused
    (``ValueError``) before anything is loaded or made.
    """
    if ros2:
        if realtime is False:
            raise ValueError("--ros2 runs on the wall clock: it cannot be --lockstep")
        realtime = True
    deployment = path if isinstance(path, Deployment) else load_deployment(path)
    attachments = attachments_for(deployment, ros2=ros2, ros2_rate_hz=ros2_rate_hz, network=network)
    return RunPlan(deployment, realtime, tuple(attachments))


def is_distributed(path: str | Path) -> bool:
    """Whether the deployment file has a ``[distributed]`` section (groups of processes).

    A file that cannot be read or parsed is not: loading it reports what is wrong.
    """
    try:
        return "distributed" in tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


@dataclass(frozen=True)
class GroupOutcome:
    """How one group's process of a distributed run ended."""

    exit_code: int
    summary: RunSummary | None
    """``None`` when the group wrote no ``summary.json`` (it crashed or was killed)."""
    log: str
    """What the process printed (stdout and stderr)."""

    @property
    def failed(self) -> bool:
        return self.summary is None or self.summary.faulted


@dataclass(frozen=True)
class DistributedRun:
    """Every group of a distributed run; group ``g`` wrote into ``out_dir / g``."""

    out_dir: Path
    groups: dict[str, GroupOutcome]

    @property
    def failed(self) -> bool:
        return any(outcome.failed for outcome in self.groups.values())


def launch_distributed(
    path: str | Path,
    *,
    duration_s: float,
    out_dir: str | Path | None = None,
    on_start: Callable[[Path], None] | None = None,
) -> DistributedRun:
    """Run every group of ``path`` on this host, each as a ``rehabpm node`` process.

    ``out_dir`` (default: a new temporary folder) gets a folder and a log per
    group; ``on_start`` is called with it before the groups start.
    """
    if out_dir is None:
        out_dir = tempfile.mkdtemp(prefix="rehabpm_distributed_")
    out = Path(out_dir)
    if on_start is not None:
        on_start(out)
    result = launch(path, duration_s=duration_s, out_dir=out)
    groups = {
        group: GroupOutcome(
            exit_code=result["exit_codes"][group],
            summary=None if summary is None else RunSummary.from_dict(summary),
            log=result["logs"][group],
        )
        for group, summary in result["summaries"].items()
    }
    return DistributedRun(out, groups)
