"""The cases that need more than :func:`~.harness.inject` or :func:`~.harness.refused`.

Each is a function ``folder -> Outcome`` (or makes one); :mod:`.table` lists them.
"""

from __future__ import annotations

import errno
import functools
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rehabpm.components.safety_events import FaultCode, Homing, Reaction, SafetyMode
from rehabpm.experiments.faults.harness import (
    CONTROLLED,
    IMMEDIATE,
    INJECT_AT_S,
    Action,
    CaseReaction,
    Outcome,
    Probe,
    Refusal,
    Stage,
    attempt,
    ended_in,
    event_lines,
    final_state,
    first_event,
    paper_twin,
    refused_outcome,
    run_paper,
    stop_then_release,
)
from rehabpm.paths import IMPORT_ROOT, PAPER_DEPLOYMENT, ROBOTS
from rehabpm.recording.bag import Ros2BagWriter
from rehabpm.recording.reader import read_bag
from rehabpm.robot import RobotFileError
from rehabpm.rt import FaultKind, RunError, RunStatus
from rehabpm.run import load_deployment, robot_of

__all__ = [
    "NARROW_WORKSPACE",
    "DiskFullBagWriter",
    "bad_robot_file",
    "counter_wrap",
    "disk_full",
    "estop_and_encoder_jump",
    "estop_reset",
    "kill_a_recording_run",
    "killed_recording",
    "nan_in",
    "overruns",
    "power_loss",
    "protective_standstill",
    "saturation",
    "stall",
]

DISK_FULL_AT_S = 2.0
NARROW_WORKSPACE = {"safety": {"workspace_max": [0.12, 0.66, 0.25, 0.12]}}
"""A workspace limit below movement 1's top: the reference leaves it."""
NOT_HOMED = Refusal(RunError, Stage.START, component="safety")
"""The safety monitor refuses to start: the run's homing is not valid."""


def estop_reset(_: Path) -> Outcome:
    out, _ = stop_then_release(
        lambda t, p: t.press_emergency_stop(),
        lambda t, p: t.release_emergency_stop(),
        release_at=5.0,
        expect={FaultCode.EMERGENCY_STOP},
        reaction_ok=CONTROLLED,
        duration_s=6.0,
    )
    out.limits["final_mode"] = SafetyMode.STOPPED.name
    out.passed = out.passed and ended_in(out, SafetyMode.STOPPED)
    return out


def protective_standstill(_: Path) -> Outcome:
    result, probe, twin = run_paper(duration_s=7.0, properties=NARROW_WORKSPACE)
    first = first_event(result.summary.safety.events, {FaultCode.WORKSPACE_LIMIT})
    t0 = None if first is None else first.time_s
    drift = probe.travel(None if t0 is None else t0 + 0.5)
    held = t0 is not None and probe.held_with_power(t0 + 0.01)
    brakes, dac, end = final_state(twin)
    out = Outcome(
        t0,
        0.0 if first else None,
        first.reaction if first else Reaction.NONE,
        probe.travel(t0),
        brakes,
        dac,
        False,
        {"hold_drift_m": drift, "held_with_power": held},
        summary=result.summary,
        probe=probe,
        twin=end,
        limits={
            "expect_codes": [FaultCode.WORKSPACE_LIMIT.name],
            "reactions_ok": [Reaction.PROTECTIVE.name],
            "max_hold_drift_m": 5e-4,
            "hold_drift_from_s": 0.5,
            "final_mode": SafetyMode.PROTECTIVE_STOP.name,
        },
    )
    out.passed = bool(
        first is not None
        and first.reaction is Reaction.PROTECTIVE
        and drift < 5e-4
        and held
        and ended_in(out, SafetyMode.PROTECTIVE_STOP)
    )
    return out


def stall(_: Path) -> Outcome:
    def hang(twin, probe: Probe) -> None:
        # The loop hangs for 0.3 s: nobody toggles the watchdog while the twin runs on.
        probe.notes["relay_before"] = twin.dio.read().watchdog_ok
        for _ in range(300):
            twin.advance(1e-3)
        probe.notes["relay_after"] = twin.dio.read().watchdog_ok
        state = twin.state()
        probe.notes["brakes_after"] = [bool(b) for b in state.brakes_engaged]
        probe.notes["amplifier_after"] = bool(state.amplifier_enabled)

    result, probe, twin = run_paper(duration_s=5.0, injections=[(INJECT_AT_S, hang)])
    notes = probe.notes
    passed = (
        notes["relay_before"]
        and not notes["relay_after"]
        and all(notes["brakes_after"])
        and not notes["amplifier_after"]
    )
    timeout = robot_of(load_deployment(PAPER_DEPLOYMENT)).cards.watchdog_timeout_s
    brakes, dac, end = final_state(twin)
    return Outcome(
        INJECT_AT_S,
        timeout,
        CaseReaction.WATCHDOG_RELAY,
        probe.travel(INJECT_AT_S),
        brakes,
        dac,
        bool(passed and brakes),
        {
            "relay_open_after_stall": not notes["relay_after"],
            "relay_closed_before_stall": bool(notes["relay_before"]),
            "brakes_after_stall": notes["brakes_after"],
            "amplifier_after_stall": notes["amplifier_after"],
            "events": [e.code.name for e in result.summary.safety.events],
        },
        summary=result.summary,
        probe=probe,
        twin=end,
        limits={"stall_s": 0.3, "watchdog_timeout_s": timeout},
    )


def overruns(in_a_row: bool) -> Callable[[Path], Outcome]:
    def run(_: Path) -> Outcome:
        def slow(twin, probe: Probe) -> None:
            probe.notes["slow"] = True

        def late(twin, t: float, probe: Probe) -> None:
            if probe.notes.get("slow") and (in_a_row or not probe.notes.get("done")):
                # One late cycle: 1.5 ms misses one deadline; every cycle: 3 ms each.
                time.sleep(0.003 if in_a_row else 0.0015)
                probe.notes["done"] = True

        fault_after = 5
        result, probe, twin = run_paper(
            duration_s=1.0,
            injections=[(0.5, slow)],
            per_cycle=late,
            realtime=True,
            # One late cycle must be counted and must not stop the run: policy "count"
            # (a hypervisor stall of this shared VM can add overruns in a row by itself).
            activity={
                "overrun_policy": "fault" if in_a_row else "count",
                "fault_after": fault_after,
                "priority": 80,
                "cpu": None,
            },
        )
        s = result.summary
        count = s.cycle.overruns
        brakes, dac, end = final_state(twin)
        if in_a_row:
            stopped = s.status is RunStatus.FAULT and s.fault_kind is FaultKind.OVERRUNS
            passed = stopped and brakes
            reaction = CaseReaction.FAULT_STOP if s.status is RunStatus.FAULT else Reaction.NONE
        else:
            passed = s.status is RunStatus.COMPLETED and count >= 1
            reaction = CaseReaction.LOGGED if count >= 1 else Reaction.NONE
        return Outcome(
            0.5,
            None,
            reaction,
            probe.travel(0.5),
            brakes,
            dac,
            bool(passed),
            {"overruns": count, "status": s.status.value, "fault": s.fault},
            summary=s,
            probe=probe,
            twin=end,
            limits={"fault_after": fault_after} if in_a_row else {"min_overruns": 1},
        )

    return run


def counter_wrap(_: Path) -> Outcome:
    twin = paper_twin()
    twin.encoder.preset(np.full(4, 2**32 - 300))  # wraps a few hundred counts into the motion
    result, probe, twin = run_paper(duration_s=8.0, twin=twin)
    s = result.summary
    err = math.inf if s.tracking is None else float(max(s.tracking.max_abs_error_m))
    raw_wrapped = bool(np.any(twin.encoder.read() < 2**31))
    brakes, dac, end = final_state(twin)
    passed = not s.safety.events and err < 1e-3 and raw_wrapped
    return Outcome(
        0.0,
        None,
        Reaction.NONE,
        0.0,
        brakes,
        dac,
        bool(passed),
        {
            "events": len(s.safety.events),
            "max_tracking_error_m": err,
            "counter_wrapped": raw_wrapped,
        },
        summary=s,
        probe=probe,
        twin=end,
        limits={"max_tracking_error_m": 1e-3},
    )


def saturation(_: Path) -> Outcome:
    u_max, ki = 0.25, 20.0
    props = {"pid": {"u_max_v": [u_max] * 4}, "safety": {"u_max_v": [u_max] * 4}}
    result, probe, twin = run_paper(duration_s=8.0, properties=props)
    first = first_event(result.summary.safety.events, {FaultCode.SATURATION})
    pid = result.graph.by_name["pid"]
    integral = max(abs(x) for x in pid.integral)
    bound = u_max / ki * 2 + 0.01  # output limit over ki, with the (e + v) start
    brakes, dac, end = final_state(twin)
    passed = first is not None and brakes and integral <= bound
    return Outcome(
        0.0,
        None if first is None else first.time_s,
        first.reaction if first else Reaction.NONE,
        probe.travel(None if first is None else first.time_s),
        brakes,
        dac,
        bool(passed),
        {"integral_abs_max_m_s": integral, "integral_bound_m_s": bound},
        summary=result.summary,
        probe=probe,
        twin=end,
        limits={"expect_codes": [FaultCode.SATURATION.name], "integral_bound_m_s": bound},
    )


class _NanTrajectory:
    def pose(self, t_s: float) -> np.ndarray:
        return np.array([0.0, math.nan, 0.0, 0.0])


def nan_in(component: str, attribute: str) -> Action:
    """An action: ``component``'s ``attribute`` becomes NaN (``trajectory``: a NaN pose)."""

    def action(twin, probe: Probe) -> None:
        target = probe.graph.by_name[component]
        if attribute == "trajectory":
            target.trajectory = _NanTrajectory()
        else:
            getattr(target, attribute)[0] = math.nan

    return action


def estop_and_encoder_jump(twin, probe: Probe) -> None:
    """Two faults in the same cycle: the emergency stop, and limb 2's counter jumps 10 mm."""
    twin.press_emergency_stop()
    twin.faults.encoder_jump(1, 500)


def power_loss(_: Path) -> Outcome:
    homing = Homing()
    homing.confirm_park_pose()
    out, twin = stop_then_release(
        lambda t, p: t.faults.power_loss(),
        lambda t, p: t.faults.power_restore(),
        release_at=5.5,
        expect={FaultCode.DRIVE_POWER_LOST},
        reaction_ok=IMMEDIATE,
        duration_s=7.0,
        homing=homing,
        measured_as="motion_after_restore_m",
    )
    # Restart: motion must be refused until homing.
    exc, probe, _ = attempt(twin=twin, homing=homing, duration_s=0.5)
    seen = None if exc is None else Refusal.of(exc, probe.graph)
    refused = seen is not None and NOT_HOMED.matches(seen)
    out.refusal = seen
    out.measured.update(restart_refused_not_homed=refused, homed_after=homing.homed)
    out.limits["restart_refusal"] = NOT_HOMED.to_dict()
    out.passed = out.passed and refused and not homing.homed
    return out


def bad_robot_file(replace: tuple[str, str], expect: Refusal) -> Callable[[Path], Outcome]:
    """A case: the paper's robot file with ``replace[0]`` replaced is refused as ``expect``."""

    def run(folder: Path) -> Outcome:
        text = (ROBOTS / "paper.toml").read_text()
        if replace[0] not in text:
            raise ValueError(f"robots/paper.toml has no {replace[0]!r} to replace")
        robot_path = folder / "robot.toml"
        robot_path.write_text(text.replace(replace[0], replace[1], 1))
        deployment = folder / "deployment.toml"
        deployment.write_text(
            PAPER_DEPLOYMENT.read_text().replace('robot = "paper"', f'robot = "{robot_path}"')
        )
        twin = paper_twin()
        try:
            robot_of(load_deployment(deployment))
        except RobotFileError as exc:
            return refused_outcome(exc, None, twin, expect=expect)
        return refused_outcome(None, None, twin, expect=expect)

    return run


def kill_a_recording_run(out: Path, *, segments: int = 3, timeout_s: float = 60.0) -> bool:
    """Start ``rehabpm run --out out`` in a process and SIGKILL it once ``segments`` exist.

    Returns whether it was still running when killed (the recording is ``out/recording``).
    """
    # The child imports the same rehabpm as this process, from a checkout or installed.
    env = {**os.environ, "PYTHONPATH": str(IMPORT_ROOT)}
    command = [sys.executable, "-m", "rehabpm.cli", "run", str(PAPER_DEPLOYMENT)]
    proc = subprocess.Popen(
        [*command, "--duration", "16", "--out", str(out)], env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(list(out.glob("recording/*.mcap"))) < segments:
            time.sleep(0.05)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    return alive


def killed_recording(folder: Path) -> Outcome:
    out = folder / "killed"
    kill_a_recording_run(out)
    stamps = [s for topic, s, _ in read_bag(out / "recording") if topic == "/joint_states"]
    passed = len(stamps) >= 1000 and bool(np.all(np.diff(stamps) == 1_000_000))
    return Outcome(
        None,
        None,
        CaseReaction.PROCESS_KILLED,
        0.0,
        True,
        [0.0] * 4,
        bool(passed),
        {"readable_messages": len(stamps)},
        limits={"min_messages": 1000, "stamp_step_ns": 1_000_000},
    )


class DiskFullBagWriter(Ros2BagWriter):
    """A bag writer on a disk that fills up: once ``disk_full()`` says so, every write
    raises ``OSError(ENOSPC)``, as a full disk does."""

    def __init__(self, *args, disk_full: Callable[[], bool], **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._disk_full = disk_full

    def write(self, topic: str, stamp_ns: int, message) -> None:
        if self._disk_full():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        super().write(topic, stamp_ns, message)


def disk_full(_: Path) -> Outcome:
    def fill(twin, probe: Probe) -> None:
        probe.notes["disk_full"] = True

    probe = Probe([(DISK_FULL_AT_S, fill)])
    writer = functools.partial(
        DiskFullBagWriter, disk_full=lambda: probe.notes.get("disk_full", False)
    )
    with tempfile.TemporaryDirectory() as tmp:
        # On the wall clock, as on the robot: in lockstep the loop runs ahead of
        # the writer, and once (in CI) it finished before the writer met the
        # full disk. The writer is a thread here (recorder_process=False), made
        # by the factory above; a real-time run's writer process fails the same
        # way (tests/test_recording_process.py).
        result, probe, twin = run_paper(
            duration_s=16.0, probe=probe, bag_writer=writer,
            out_dir=Path(tmp) / "run", realtime=True, recorder_process=False,
        )  # fmt: skip
    s = result.summary
    brakes, dac, end = final_state(twin)
    passed = (
        s.status is RunStatus.FAULT
        and s.fault_kind is FaultKind.COMPONENT
        and s.fault_component == "recorder"
        and brakes
    )
    detected = None if s.fault_time_s is None else s.fault_time_s - DISK_FULL_AT_S
    return Outcome(
        DISK_FULL_AT_S,
        detected,
        CaseReaction.FAULT_STOP if s.status is RunStatus.FAULT else Reaction.NONE,
        probe.travel(DISK_FULL_AT_S),
        brakes,
        dac,
        bool(passed),
        {"status": s.status.value, "fault": s.fault, "events": event_lines(s.safety.events)},
        summary=s,
        probe=probe,
        twin=end,
        limits={"fault_kind": FaultKind.COMPONENT.value, "fault_component": "recorder"},
    )
