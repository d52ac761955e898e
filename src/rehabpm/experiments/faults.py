"""The fault-injection campaign (``rehabpm faults --out DIR``): every case on the twin.

Each case runs ``deployments/paper_pid.toml`` (movement 1, with the safety
monitor) on a fresh twin, injects one fault (or two), and judges the outcome
against a criterion in numbers. ``DIR/faults.json`` holds one entry per case:
``id``, ``description``, ``injected_at_s``, ``detected_after_s``, ``reaction``,
``max_overshoot_m``, ``final_brakes_engaged``, ``final_dac_volts``, ``passed``,
plus the criterion and what was measured. ``docs/safety.md`` lists the cases.

``max_overshoot_m`` is the largest distance any joint travelled (the twin's
truth) from where it was when the fault was detected, until the end of the
run; for faults refused before motion it is the motion of the whole run.
"""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rehabpm.components.safety import Homing
from rehabpm.run import (
    REPO,
    load_deployment,
    movement_properties,
    robot_of,
    run_deployment,
)

__all__ = ["CASES", "Case", "kill_a_recording_run", "run_campaign", "run_case"]

PAPER_PID = REPO / "deployments" / "paper_pid.toml"
INJECT_AT_S = 4.0
DISK_FULL_AT_S = 2.0
COUNT_M = 1.0 / 50000.0  # one x1 count on limbs 1-3


@dataclass
class Outcome:
    """What a case measured."""

    injected_at_s: float | None
    detected_after_s: float | None
    reaction: str
    max_overshoot_m: float
    final_brakes_engaged: bool
    final_dac_volts: list[float]
    passed: bool
    measured: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Case:
    id: str
    description: str
    criterion: str
    run: Callable[[Path], Outcome]
    fast: bool = True
    """Part of the test suite's quick campaign."""


# --------------------------------------------------------------------------- #
# Harness
# --------------------------------------------------------------------------- #


class _Probe:
    """Called before every period: injects at the chosen times, follows the true joints."""

    def __init__(self, injections: list[tuple[float, Callable]], per_cycle: Callable | None = None):
        self.injections = sorted(injections, key=lambda item: item[0])
        self.per_cycle = per_cycle
        self.q_true: list[list[float]] = []
        self.powered: list[bool] = []
        self.braked: list[bool] = []
        self.times: list[float] = []
        self.context: dict = {}

    def __call__(self, twin, t: float) -> None:
        while self.injections and t >= self.injections[0][0] - 1e-12:
            _, action = self.injections.pop(0)
            action(twin, self.context)
        if self.per_cycle is not None:
            self.per_cycle(twin, t, self.context)
        q, powered, braked, _ = twin.drive_status()
        self.times.append(t)
        self.q_true.append(q)
        self.powered.append(powered)
        self.braked.append(braked)


def _final(twin) -> tuple[bool, list[float]]:
    """Brakes and the DAC's commanded volts at the end (after the stop path)."""
    state = twin.state()
    return bool(state.brakes_engaged.all()), twin.drive_status()[3]


def _held_with_power(probe: _Probe, from_s: float) -> bool:
    """Power on and brakes off at every cycle from ``from_s`` to the end (a protective hold)."""
    k = int(np.searchsorted(np.array(probe.times), from_s))
    return bool(k < len(probe.times) and all(probe.powered[k:]) and not any(probe.braked[k:]))


def _overshoot(probe: _Probe, from_s: float | None) -> float:
    if not probe.q_true:
        return 0.0
    q = np.array(probe.q_true)
    t = np.array(probe.times)
    start = 0 if from_s is None else int(np.searchsorted(t, from_s))
    start = min(start, len(q) - 1)
    return float(np.max(np.abs(q[start:] - q[start])))


def _run(
    *,
    duration_s: float,
    injections: list[tuple[float, Callable]] = (),
    properties: dict | None = None,
    twin=None,
    homing: Homing | None = None,
    deployment: Path = PAPER_PID,
    cycle_hook: Callable | None = None,
    **kwargs,
):
    probe = _Probe(list(injections), cycle_hook)
    from rehabpm.twin import Twin

    loaded = load_deployment(deployment)
    twin = twin or Twin(robot_of(loaded), seed=0)
    probe.context["twin"] = twin
    run = run_deployment(
        deployment,
        duration_s=duration_s,
        properties=properties,
        twin=twin,
        homing=homing,
        plant_hook=probe,
        context=probe.context,
        **kwargs,
    )
    return run, probe, twin


def _injected_outcome(
    run,
    probe,
    twin,
    *,
    injected_at: float,
    expect: set[str],
    reaction_ok: set[str],
    max_detect_s: float,
    max_overshoot_m: float,
    brakes_on: bool = True,
    extra: Callable[[dict], bool] | None = None,
) -> Outcome:
    events = run.summary["safety"]["events"]
    after = [e for e in events if e["time_s"] >= injected_at - 1e-9]
    first = next((e for e in after if e["code"] in expect), None)
    detected = None if first is None else first["time_s"] - injected_at
    reaction = "NONE" if not after else max(after, key=lambda e: -e["stop_category"])["reaction"]
    brakes, dac = _final(twin)
    overshoot = _overshoot(probe, None if first is None else first["time_s"])
    measured = {
        "events": [f"{e['time_s']:.3f} s {e['code']} -> {e['reaction']}" for e in events],
        "final_mode": run.summary["safety"]["final_mode"],
        "status": run.summary["status"],
    }
    passed = (
        first is not None
        and detected <= max_detect_s
        and reaction in reaction_ok
        and overshoot <= max_overshoot_m
        and brakes
        and all(abs(v) < 1e-9 for v in dac)
    )
    if not brakes_on and first is not None:
        # A protective stop: it must hold with power on (brakes off) until the run ends.
        held = _held_with_power(probe, first["time_s"] + 0.01)
        measured["held_with_power"] = held
        passed = passed and held
    if extra is not None:
        passed = passed and extra(measured)
    return Outcome(injected_at, detected, reaction, overshoot, brakes, dac, bool(passed), measured)


def _refused_outcome(exc: Exception | None, twin, *, expect_text: str) -> Outcome:
    brakes, dac = _final(twin)
    message = "" if exc is None else str(exc)
    passed = exc is not None and expect_text in message and brakes and all(v == 0 for v in dac)
    passed = passed and not twin.state().amplifier_enabled and twin.state().time_s == 0.0
    return Outcome(
        None,
        0.0 if exc is not None else None,
        "REFUSED_BEFORE_START" if exc else "NONE",
        0.0,
        brakes,
        dac,
        bool(passed),
        {"error": message[:400]},
    )


def _refused(expect_text: str, **kwargs) -> Callable[[Path], Outcome]:
    def run(_: Path) -> Outcome:
        from rehabpm.rt import DeploymentError, RunError
        from rehabpm.twin import Twin

        twin = kwargs.pop("twin_factory", lambda: Twin(robot_of(load_deployment(PAPER_PID))))()
        setup = kwargs.pop("setup", None)
        if setup is not None:
            setup(twin)
        try:
            _run(duration_s=1.0, twin=twin, **kwargs)
        except (RunError, DeploymentError, ValueError) as exc:
            return _refused_outcome(exc, twin, expect_text=expect_text)
        return _refused_outcome(None, twin, expect_text=expect_text)

    return run


def _inject(
    action: Callable,
    *,
    expect: set[str],
    reaction_ok: set[str],
    max_detect_s: float,
    max_overshoot_m: float,
    duration_s: float = 6.0,
    at: float = INJECT_AT_S,
    brakes_on: bool = True,
    more: list | None = None,
    **kwargs,
) -> Callable[[Path], Outcome]:
    def run(_: Path) -> Outcome:
        injections = [(at, action), *(more or [])]
        result, probe, twin = _run(duration_s=duration_s, injections=injections, **kwargs)
        return _injected_outcome(
            result,
            probe,
            twin,
            injected_at=at,
            expect=expect,
            reaction_ok=reaction_ok,
            max_detect_s=max_detect_s,
            max_overshoot_m=max_overshoot_m,
            brakes_on=brakes_on,
        )

    return run


CONTROLLED = {"CONTROLLED", "IMMEDIATE"}
IMMEDIATE = {"IMMEDIATE"}


# --------------------------------------------------------------------------- #
# Cases that need more than one injection
# --------------------------------------------------------------------------- #


def _estop_reset(_: Path) -> Outcome:
    result, probe, twin = _run(
        duration_s=6.0,
        injections=[
            (INJECT_AT_S, lambda t, c: t.press_emergency_stop()),
            (5.0, lambda t, c: t.release_emergency_stop()),
        ],
    )
    out = _injected_outcome(
        result,
        probe,
        twin,
        injected_at=INJECT_AT_S,
        expect={"EMERGENCY_STOP"},
        reaction_ok=CONTROLLED,
        max_detect_s=0.002,
        max_overshoot_m=0.005,
    )
    q = np.array(probe.q_true)
    after = q[int(5.0 / 1e-3) :]
    still = float(np.max(np.abs(after - after[0])))
    out.measured["motion_after_release_m"] = still
    out.passed = out.passed and still <= COUNT_M and out.measured["final_mode"] == "STOPPED"
    return out


def _protective_standstill(_: Path) -> Outcome:
    # The workspace limit is set below the movement's top: the reference leaves it.
    props = {"safety": {"workspace_max": [0.12, 0.66, 0.25, 0.12]}}
    result, probe, twin = _run(duration_s=7.0, properties=props)
    events = result.summary["safety"]["events"]
    first = next((e for e in events if e["code"] == "WORKSPACE_LIMIT"), None)
    t0 = None if first is None else first["time_s"]
    q = np.array(probe.q_true)
    hold = q[int((t0 + 0.5) / 1e-3) :] if t0 is not None else q
    drift = float(np.max(np.abs(hold - hold[0])))
    state = twin.state()
    held = t0 is not None and _held_with_power(probe, t0 + 0.01)
    passed = (
        first is not None
        and first["reaction"] == "PROTECTIVE"
        and drift < 5e-4
        and held
        and result.summary["safety"]["final_mode"] == "PROTECTIVE_STOP"
    )
    return Outcome(
        t0,
        0.0 if first else None,
        first["reaction"] if first else "NONE",
        _overshoot(probe, t0),
        bool(state.brakes_engaged.all()),
        twin.dac.read_back().tolist(),
        bool(passed),
        {"hold_drift_m": drift, "held_with_power": held},
    )


def _protective_escalates(_: Path) -> Outcome:
    props = {"safety": {"workspace_max": [0.12, 0.66, 0.25, 0.12]}}
    result, probe, twin = _run(
        duration_s=8.0,
        properties=props,
        injections=[(6.0, lambda t, c: t.set_external_load(force_f_n=(0.0, 0.0, -1500.0)))],
    )
    out = _injected_outcome(
        result,
        probe,
        twin,
        injected_at=6.0,
        expect={"STANDSTILL_VIOLATED", "OVERLOAD", "FOLLOWING_ERROR"},
        reaction_ok=CONTROLLED,
        max_detect_s=0.5,
        max_overshoot_m=0.02,
    )
    return out


def _stall(_: Path) -> Outcome:
    def hang(twin, ctx):
        # The loop hangs for 0.3 s: nobody toggles the watchdog while the twin runs on.
        ctx["relay_before"] = twin.dio.read().watchdog_ok
        for _ in range(300):
            twin.advance(1e-3)
        ctx["relay_after"] = twin.dio.read().watchdog_ok
        ctx["state_after"] = twin.state()

    result, probe, twin = _run(duration_s=5.0, injections=[(INJECT_AT_S, hang)])
    ctx = probe.context
    state = ctx["state_after"]
    passed = (
        ctx["relay_before"]
        and not ctx["relay_after"]
        and state.brakes_engaged.all()
        and not state.amplifier_enabled
    )
    timeout = robot_of(load_deployment(PAPER_PID)).cards.watchdog_timeout_s
    brakes, dac = _final(twin)
    return Outcome(
        INJECT_AT_S,
        timeout,
        "WATCHDOG_RELAY",
        _overshoot(probe, INJECT_AT_S),
        brakes,
        dac,
        bool(passed and brakes),
        {
            "relay_open_after_stall": not ctx["relay_after"],
            "events": [e["code"] for e in result.summary["safety"]["events"]],
        },
    )


def _overruns(in_a_row: bool) -> Callable[[Path], Outcome]:
    def run(_: Path) -> Outcome:
        def slow(twin, ctx):
            ctx["slow"] = True

        def hook(twin, t, ctx):
            if ctx.get("slow") and (in_a_row or not ctx.get("done")):
                # One late cycle: 1.5 ms misses one deadline; every cycle: 3 ms each.
                time.sleep(0.003 if in_a_row else 0.0015)
                ctx["done"] = True

        result, probe, twin = _run(
            duration_s=1.0,
            injections=[(0.5, slow)],
            realtime=True,
            # One late cycle must be counted and must not stop the run: policy "count"
            # (a hypervisor stall of this shared VM can add overruns in a row by itself).
            activity={
                "overrun_policy": "fault" if in_a_row else "count",
                "fault_after": 5,
                "priority": 80,
                "cpu": None,
            },
            cycle_hook=hook,
        )
        s = result.summary
        overruns = s["cycle"]["overruns"]
        brakes, dac = _final(twin)
        if in_a_row:
            passed = s["status"] == "fault" and "overruns in a row" in (s["fault"] or "") and brakes
            reaction = "FAULT_STOP"
        else:
            passed = s["status"] == "completed" and overruns >= 1
            reaction = "LOGGED"
        return Outcome(
            0.5,
            None,
            reaction,
            _overshoot(probe, 0.5),
            brakes,
            dac,
            bool(passed),
            {"overruns": overruns, "status": s["status"], "fault": s["fault"]},
        )

    return run


def _counter_wrap(_: Path) -> Outcome:
    from rehabpm.twin import Twin

    twin = Twin(robot_of(load_deployment(PAPER_PID)))
    twin.encoder.preset(np.full(4, 2**32 - 300))  # wraps a few hundred counts into the motion
    result, _, twin = _run(duration_s=8.0, twin=twin)
    events = result.summary["safety"]["events"]
    err = max(result.summary["tracking"]["max_abs_error_m"])
    raw_wrapped = bool(np.any(twin.encoder.read() < 2**31))
    brakes, dac = _final(twin)
    passed = not events and err < 1e-3 and raw_wrapped
    return Outcome(
        0.0,
        None,
        "NONE",
        0.0,
        brakes,
        dac,
        bool(passed),
        {"events": len(events), "max_tracking_error_m": err, "counter_wrapped": raw_wrapped},
    )


def _saturation(_: Path) -> Outcome:
    props = {"pid": {"u_max_v": [0.25] * 4}, "safety": {"u_max_v": [0.25] * 4}}
    result, probe, twin = _run(duration_s=8.0, properties=props)
    events = result.summary["safety"]["events"]
    first = next((e for e in events if e["code"] == "SATURATION"), None)
    pid = result.graph.by_name["pid"]
    integral = max(abs(x) for x in pid.integral)
    bound = 0.25 / 20.0 * 2 + 0.01  # output limit over ki, with the (e + v) start
    brakes, dac = _final(twin)
    passed = first is not None and brakes and integral <= bound
    return Outcome(
        0.0,
        None if first is None else first["time_s"],
        first["reaction"] if first else "NONE",
        _overshoot(probe, None if first is None else first["time_s"]),
        brakes,
        dac,
        bool(passed),
        {"integral_abs_max_m_s": integral, "integral_bound_m_s": bound},
    )


def _nan_in(component: str, attribute: str) -> Callable:
    def inject(twin, ctx):
        target = ctx["graph"].by_name[component]
        if attribute == "trajectory":
            target.trajectory = _NanTrajectory()
        else:
            values = getattr(target, attribute)
            values[0] = math.nan

    return inject


class _NanTrajectory:
    def pose(self, t_s: float) -> np.ndarray:
        return np.array([0.0, math.nan, 0.0, 0.0])


def _power_loss(_: Path) -> Outcome:
    homing = Homing()
    homing.confirm_park_pose()
    result, probe, twin = _run(
        duration_s=7.0,
        homing=homing,
        injections=[
            (INJECT_AT_S, lambda t, c: t.faults.power_loss()),
            (5.5, lambda t, c: t.faults.power_restore()),
        ],
    )
    out = _injected_outcome(
        result,
        probe,
        twin,
        injected_at=INJECT_AT_S,
        expect={"DRIVE_POWER_LOST"},
        reaction_ok=IMMEDIATE,
        max_detect_s=0.002,
        max_overshoot_m=0.005,
    )
    q = np.array(probe.q_true)
    after = q[int(5.5 / 1e-3) :]
    still = float(np.max(np.abs(after - after[0])))
    from rehabpm.rt import RunError

    try:  # restart: motion must be refused until homing
        _run(duration_s=0.5, twin=twin, homing=homing)
        refused = False
    except RunError as exc:
        refused = "not homed" in str(exc)
    out.measured.update(motion_after_restore_m=still, restart_refused_not_homed=refused)
    out.passed = out.passed and still <= COUNT_M and refused and not homing.homed
    return out


def _two_at_once(_: Path) -> Outcome:
    def both(twin, ctx):
        twin.press_emergency_stop()
        twin.faults.encoder_jump(1, 500)

    return _inject(
        both,
        expect={"EMERGENCY_STOP", "ENCODER_JUMP"},
        reaction_ok=IMMEDIATE,
        max_detect_s=0.002,
        max_overshoot_m=0.005,
    )(_)


def _fault_during_stop(_: Path) -> Outcome:
    result, probe, twin = _run(
        duration_s=6.0,
        injections=[
            (INJECT_AT_S, lambda t, c: t.press_emergency_stop()),
            (INJECT_AT_S + 0.01, lambda t, c: t.faults.encoder_jump(0, 400)),
        ],
    )
    out = _injected_outcome(
        result,
        probe,
        twin,
        injected_at=INJECT_AT_S,
        expect={"EMERGENCY_STOP"},
        reaction_ok=IMMEDIATE,
        max_detect_s=0.002,
        max_overshoot_m=0.01,
    )
    codes = [e["code"] for e in result.summary["safety"]["events"]]
    out.passed = out.passed and "ENCODER_JUMP" in codes
    return out


def _bad_robot_file(replace: tuple[str, str], expect: str) -> Callable[[Path], Outcome]:
    def run(folder: Path) -> Outcome:
        from rehabpm.robot import RobotFileError
        from rehabpm.twin import Twin

        text = (REPO / "robots" / "paper.toml").read_text()
        assert replace[0] in text, replace[0]
        robot_path = folder / "robot.toml"
        robot_path.write_text(text.replace(replace[0], replace[1], 1))
        deployment = folder / "deployment.toml"
        deployment.write_text(
            PAPER_PID.read_text().replace('robot = "paper"', f'robot = "{robot_path}"')
        )
        twin = Twin(robot_of(load_deployment(PAPER_PID)))
        try:
            robot_of(load_deployment(deployment))
        except RobotFileError as exc:
            return _refused_outcome(exc, twin, expect_text=expect)
        return _refused_outcome(None, twin, expect_text=expect)

    return run


def kill_a_recording_run(out: Path, *, segments: int = 3, timeout_s: float = 60.0) -> bool:
    """Start ``rehabpm run --out out`` in a process and SIGKILL it once ``segments`` exist.

    Returns whether it was still running when killed (the recording is ``out/recording``).
    """
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    command = [sys.executable, "-m", "rehabpm.cli", "run", str(PAPER_PID), "--duration", "16"]
    proc = subprocess.Popen(
        [*command, "--out", str(out)], env=env,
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


def _killed_recording(folder: Path) -> Outcome:
    from rehabpm.recording.mcap import read_bag

    out = folder / "killed"
    kill_a_recording_run(out)
    stamps = [s for topic, s, _ in read_bag(out / "recording") if topic == "/joint_states"]
    passed = len(stamps) >= 1000 and bool(np.all(np.diff(stamps) == 1_000_000))
    return Outcome(
        None,
        None,
        "PROCESS_KILLED",
        0.0,
        True,
        [0.0] * 4,
        bool(passed),
        {"readable_messages": len(stamps)},
    )


def _disk_full(_: Path) -> Outcome:
    def fill(twin, ctx):
        ctx["disk_full"] = True

    def fail_writes(ctx):
        def write(self, topic, stamp_ns, message, _original=None):
            if ctx.get("disk_full"):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return _original(self, topic, stamp_ns, message)

        return write

    from rehabpm.recording import mcap

    original = mcap.Ros2BagWriter.write
    with tempfile.TemporaryDirectory() as tmp:
        probe_ctx: dict = {}
        patched = fail_writes(probe_ctx)
        mcap.Ros2BagWriter.write = lambda self, t, s, m: patched(self, t, s, m, _original=original)
        try:
            # On the wall clock, as on the robot: in lockstep the loop runs ahead of
            # the writer, and once (in CI) it finished before the writer met the
            # full disk. The writer is a thread here (recorder_process=False) so that
            # the failing write above reaches it; a real-time run's writer process
            # fails the same way (tests/test_recording_process.py).
            probe = _Probe(
                [(DISK_FULL_AT_S, lambda t, c: probe_ctx.__setitem__("disk_full", True))]
            )
            from rehabpm.twin import Twin

            twin = Twin(robot_of(load_deployment(PAPER_PID)))
            result = run_deployment(
                PAPER_PID, duration_s=16.0, out_dir=Path(tmp) / "run", twin=twin,
                plant_hook=probe, realtime=True, recorder_process=False,
            )  # fmt: skip
        finally:
            mcap.Ros2BagWriter.write = original
    s = result.summary
    brakes, dac = _final(twin)
    passed = s["status"] == "fault" and "recording" in (s["fault"] or "") and brakes
    detected = None
    if s.get("fault_time_s") is not None:
        detected = s["fault_time_s"] - DISK_FULL_AT_S
    return Outcome(
        DISK_FULL_AT_S,
        detected,
        "FAULT_STOP" if s["status"] == "fault" else "NONE",
        _overshoot(probe, DISK_FULL_AT_S),
        brakes,
        dac,
        bool(passed),
        {"status": s["status"], "fault": s["fault"]},
    )


# --------------------------------------------------------------------------- #
# The campaign
# --------------------------------------------------------------------------- #

CASES: list[Case] = [
    Case(
        "estop_during_motion",
        "emergency stop pressed during movement 1",
        "detected within 2 ms, category 1 (controlled), joints travel <= 5 mm, brakes on, 0 V",
        _inject(
            lambda t, c: t.press_emergency_stop(),
            expect={"EMERGENCY_STOP"},
            reaction_ok=CONTROLLED,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "estop_reset_no_restart",
        "emergency stop, then released: reset never restarts motion",
        "as above, and < 1 count of motion after the release, mode stays STOPPED",
        _estop_reset,
    ),
    Case(
        "protective_stop_standstill",
        "reference leaves the Cartesian range: protective stop",
        "category 2: power stays on, brakes off, the hold drifts < 0.5 mm",
        _protective_standstill,
    ),
    Case(
        "protective_stop_push",
        "a push while holding a protective stop",
        "motion while holding escalates to category 1 within 0.5 s; joints <= 20 mm; brakes on",
        _protective_escalates,
    ),
    Case(
        "loop_stall_watchdog",
        "the loop hangs for 0.3 s (process hang)",
        "the watchdog relay opens, drives off, brakes on (hardware path, 50 ms timeout)",
        _stall,
    ),
    Case(
        "one_overrun",
        "one deadline overrun (real-time executor)",
        "logged (>= 1 overrun counted), the run completes",
        _overruns(False),
        fast=True,
    ),
    Case(
        "overruns_in_a_row",
        "a 3 ms compute time every cycle (real-time executor, limit 5)",
        "fault stop after 5 overruns in a row, brakes on",
        _overruns(True),
        fast=True,
    ),
    Case(
        "encoder_frozen",
        "limb 1's encoder stops counting while driving",
        "a fault within 0.5 s (frozen, following error or overload), category 0/1, "
        "joints <= 10 mm, brakes on",
        _inject(
            lambda t, c: t.faults.freeze_encoder(0),
            expect={"ENCODER_FROZEN", "FOLLOWING_ERROR", "OVERLOAD"},
            reaction_ok=CONTROLLED,
            max_detect_s=0.5,
            max_overshoot_m=0.01,
        ),
    ),
    Case(
        "encoder_jump",
        "limb 2's counter jumps by 500 counts (10 mm)",
        "detected within 2 ms, category 0, joints <= 5 mm, brakes on",
        _inject(
            lambda t, c: t.faults.encoder_jump(1, 500),
            expect={"ENCODER_JUMP"},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "counter_wrap",
        "the 32-bit counters wrap at 2^32 during the movement",
        "no fault, tracking error < 1 mm",
        _counter_wrap,
    ),
    Case(
        "motor_runaway",
        "limb 3's drive applies +12 V whatever the command",
        "a fault within 0.2 s, category 0/1, joints <= 20 mm, brakes on",
        _inject(
            lambda t, c: t.faults.motor_runaway(2, 12.0),
            expect={
                "MOTOR_RUNAWAY",
                "FOLLOWING_ERROR",
                "VELOCITY_LIMIT",
                "ENCODER_JUMP",
                "OVERLOAD",
            },
            reaction_ok=CONTROLLED,
            max_detect_s=0.2,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "following_error",
        "limb 3's drive dies (0 V, shorted)",
        "following error within 1 s, category 1, joints <= 20 mm, brakes on",
        _inject(
            lambda t, c: t.faults.motor_runaway(2, 0.0),
            expect={"FOLLOWING_ERROR", "SATURATION"},
            reaction_ok=CONTROLLED,
            max_detect_s=1.0,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "dac_saturation",
        "the PID's output limited to 0.25 V: sustained saturation",
        "saturation fault, brakes on, the integral stays within u_max / ki",
        _saturation,
    ),
    Case(
        "nan_reference",
        "the reference becomes NaN",
        "protective stop within 2 ms, no NaN reaches the DAC, brakes off (holding)",
        _inject(
            _nan_in("reference", "trajectory"),
            expect={"REFERENCE_NOT_FINITE"},
            reaction_ok={"PROTECTIVE"},
            max_detect_s=0.002,
            max_overshoot_m=0.002,
            brakes_on=False,
        ),
    ),
    Case(
        "nan_gain",
        "a PID gain is NaN in the deployment file",
        "refused before start; drives never enabled",
        _refused("kp_v_per_m", properties={"pid": {"kp_v_per_m": [math.nan, 1.0, 1.0, 1.0]}}),
    ),
    Case(
        "nan_sensor",
        "the velocity estimate becomes NaN",
        "category 0 within 2 ms; brakes on; 0 V",
        _inject(
            _nan_in("velocity", "_v"),
            expect={"SENSOR_NOT_FINITE"},
            reaction_ok=IMMEDIATE,
            max_detect_s=0.002,
            max_overshoot_m=0.005,
        ),
    ),
    Case(
        "target_outside_workspace",
        "movement 1 centred at z = 0.95 m (beyond the strokes)",
        "refused before start",
        _refused(
            "leaves the limits",
            properties=movement_properties("paper_movement_1", z_center_m=0.95),
        ),
    ),
    Case(
        "trajectory_too_fast",
        "movement 1 at 1 Hz",
        "refused before start",
        _refused(
            "too fast",
            properties=movement_properties("paper_movement_1", frequency_hz=1.0),
        ),
    ),
    Case(
        "near_singular_path",
        "movement 1 with yaw +/- 0.12 rad (the singular yaw is 0.135)",
        "refused before start",
        _refused(
            "singularity",
            properties=movement_properties("paper_movement_1", yaw_amplitude_rad=0.12),
        ),
    ),
    Case(
        "power_loss_restart",
        "mains lost mid-movement, restored 1.5 s later",
        "category 0 within 2 ms, brakes hold, no motion after power returns, restart refused "
        "(not homed)",
        _power_loss,
    ),
    Case(
        "self_test_estop",
        "start-up with the emergency stop pressed",
        "refused before start",
        _refused("emergency stop is pressed", setup=lambda t: t.press_emergency_stop()),
    ),
    Case(
        "self_test_dac",
        "start-up with an analog output stuck at 0.5 V",
        "refused before start",
        _refused("not at 0 V", setup=lambda t: t.faults.stick_dac(0.5)),
    ),
    Case(
        "self_test_counters",
        "start-up with a dead counter card",
        "refused before start",
        _refused("counter card does not answer", setup=lambda t: t.faults.kill_encoder_card()),
    ),
    Case(
        "self_test_config",
        "a safety limit wider than the mechanism (velocity limit 5 m/s)",
        "refused before start",
        _refused(
            "wider than the mechanism",
            properties={"safety": {"velocity_limit_m_s": [5.0, 0.15, 0.15, 0.12]}},
        ),
    ),
    Case(
        "motion_before_homing",
        "start without homing",
        "refused before start",
        _refused("not homed", homing=Homing()),
    ),
    Case(
        "external_overload",
        "a 1200 N push down on the platform (a patient)",
        "overload or following error within 0.2 s, category 1, joints <= 20 mm, brakes on",
        _inject(
            lambda t, c: t.set_external_load(force_f_n=(0.0, 0.0, -1200.0)),
            expect={"OVERLOAD", "FOLLOWING_ERROR", "SATURATION"},
            reaction_ok=CONTROLLED,
            max_detect_s=0.2,
            max_overshoot_m=0.02,
        ),
    ),
    Case(
        "two_faults_at_once",
        "emergency stop and an encoder jump in the same cycle",
        "both logged, category 0, brakes on",
        _two_at_once,
    ),
    Case(
        "fault_during_stop",
        "an encoder jump during an emergency stop's deceleration",
        "escalates to category 0, brakes on",
        _fault_during_stop,
    ),
    Case(
        "config_missing_key",
        "robot file without its torque constant",
        "refused before start",
        _bad_robot_file(("torque_constant_nm_per_a = 0.0302\n", ""), "torque_constant_nm_per_a"),
    ),
    Case(
        "config_wrong_range",
        "robot file with a negative screw lead",
        "refused before start",
        _bad_robot_file(("screw_lead_m = [0.010,", "screw_lead_m = [-0.010,"), "screw_lead_m"),
    ),
    Case(
        "config_nan",
        "robot file with a NaN supply voltage",
        "refused before start",
        _bad_robot_file(("supply_voltage_v = 24.0", "supply_voltage_v = nan"), "supply_voltage_v"),
    ),
    Case(
        "config_limit_wider",
        "robot file whose stroke minimum is above its maximum",
        "refused before start",
        _bad_robot_file(
            ("prismatic_min_m = [0.6537,", "prismatic_min_m = [0.9537,"), "prismatic_min_m"
        ),
    ),
    Case(
        "recording_killed",
        "the recording process is killed (SIGKILL)",
        "the recording stays readable: >= 1000 messages without a gap",
        _killed_recording,
        fast=False,
    ),
    Case(
        "disk_full",
        "the disk fills up while recording",
        "the run stops with a fault naming the recording; brakes on",
        _disk_full,
    ),
]


def run_case(case: Case, folder: Path) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    outcome = case.run(folder)
    return {
        "id": case.id,
        "description": case.description,
        "criterion": case.criterion,
        "injected_at_s": outcome.injected_at_s,
        "detected_after_s": outcome.detected_after_s,
        "reaction": outcome.reaction,
        "max_overshoot_m": outcome.max_overshoot_m,
        "final_brakes_engaged": outcome.final_brakes_engaged,
        "final_dac_volts": outcome.final_dac_volts,
        "passed": outcome.passed,
        "measured": outcome.measured,
        "wall_s": time.perf_counter() - start,
    }


def run_campaign(
    out: str | Path,
    *,
    only_fast: bool = False,
    ids: list[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run the cases and write ``out/faults.json``; returns the entries."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for case in CASES:
        if (only_fast and not case.fast) or (ids and case.id not in ids):
            continue
        if progress is not None:
            progress(case.id)
        results.append(run_case(case, out / case.id))
    (out / "faults.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    return results
