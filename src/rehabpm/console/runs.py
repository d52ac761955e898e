"""The console's side of a run: spawn the runner, keep its heartbeat, relay its live data.

A session or a calibration runs in a process of its own (:mod:`.runner`,
``python -m rehabpm.console.runner``), started in a new process session so that
it outlives a killed console. Nothing of the console runs in that process; the
two meet in the runner's :class:`~rehabpm.console.link.OperatorChannel`
(shared memory), whose spec the runner writes into a file this module names.

:class:`RunManager` (one per console) starts at most one run at a time and,
while it goes, runs two threads:

- the **heartbeat** (10 Hz, :meth:`OperatorChannel.heartbeat`): if the console
  dies or hangs, the heartbeat stops and the loop's ``OPERATOR_LOST`` protective
  stop ends the run (docs/safety.md);
- the **watcher** (50 Hz): drains the live ring into a bounded history of
  samples (time, knee angle, interaction force, tracking error, effort), reads
  the safety events and the runner's status, and notices the runner's exit.

The live feed (``/ws/live``) reads :meth:`RunManager.live_message`, which never
waits for the run.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import secrets
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rehabpm.components.safety_events import SafetyMode
from rehabpm.console.link import LIVE_COLUMNS, OperatorChannel
from rehabpm.console.runner import DB_ENV
from rehabpm.console.scene import SceneBuilder
from rehabpm.rt.realtime import RealtimeSetup

__all__ = [
    "HISTORY_SAMPLES",
    "NoRunError",
    "RunBusyError",
    "RunManager",
    "RunState",
]

DEFAULT_ROBOT = "upv_lab_config1"
HEARTBEAT_PERIOD_S = 0.1
"""The heartbeat's period (10 Hz; the loop holds after 0.5 s without one)."""
HEARTBEAT_PRIORITY = 10
"""``SCHED_FIFO`` priority of the heartbeat's thread: above every normal task, below the
loop's (80, ``deployments/interaction.toml``) and its helpers'."""
WATCH_PERIOD_S = 0.02
"""How often the watcher drains the live ring (50 Hz: the rate the loop publishes at)."""
HISTORY_SAMPLES = 3000
"""Samples kept for the plots (60 s at 50 Hz)."""
LOOP_SILENT_S = 0.5
"""No live row for this long: the exercise's loop has ended (it publishes at 50 Hz, paused
or not)."""
START_TIMEOUT_S = 90.0
"""How long the runner may take to make its channel (imports, database) before the start
is given up."""

_COLUMN = {name: i for i, name in enumerate(LIVE_COLUMNS)}
_Q = [_COLUMN[f"q{i}"] for i in range(4)]
_Q_REF = [_COLUMN[f"q_ref{i}"] for i in range(4)]
_WRENCH = [_COLUMN[name] for name in ("fx", "fy", "fz", "mx", "my", "mz")]
_POSE = [_COLUMN[name] for name in ("x", "z", "pitch", "yaw")]


class RunBusyError(RuntimeError):
    """A run is going already (the console runs one at a time): HTTP 409."""


class NoRunError(RuntimeError):
    """No run is going to pause, resume or stop: HTTP 409."""


class RunState:
    """What the console shows in ``run-state`` (strings: they go to JSON as they are)."""

    IDLE = "idle"
    STARTING = "starting"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"
    BETWEEN = "between"
    FINISHED = "finished"
    REFUSED = "refused"
    """Refused before motion: the program does not fit the patient (no run started), or
    the session ended refused."""
    FAILED = "failed"


@dataclass
class _Run:
    """One run of the runner process, as the console follows it."""

    kind: str  # "session" | "calibration"
    patient: str
    program: str | None
    operator: str
    robot: str
    process: subprocess.Popen
    spec_file: Path
    result_file: Path
    log_file: Path
    scene: SceneBuilder
    started_wall_s: float = field(default_factory=time.time)
    state: str = RunState.STARTING
    channel: OperatorChannel | None = None
    status: dict = field(default_factory=dict)
    events: dict[tuple, dict] = field(default_factory=dict)
    result: dict | None = None
    error: str | None = None
    safety_mode: str | None = None
    paused: bool = False
    stop_requested: str | None = None  # "end" | "estop"
    stop_requested_monotonic_s: float | None = None
    last_row: np.ndarray | None = None
    last_row_monotonic_s: float = 0.0
    heartbeat_gap_max_s: float = 0.0
    heartbeat_scheduling: str = ""
    rows: int = 0
    fit: dict | None = None
    """The fitting to the patient's range the therapist accepted (``ProgramFit.to_dict``)."""
    done: threading.Event = field(default_factory=threading.Event)

    @property
    def active(self) -> bool:
        return not self.done.is_set()

    def describe(self) -> dict:
        status = self.status
        return {
            "state": self.state,
            "kind": self.kind,
            "patient": self.patient,
            "program": self.program,
            "operator": self.operator,
            "robot": self.robot,
            "runner_pid": self.process.pid,
            "session_id": (self.result or {}).get("session_id", status.get("session_id")),
            "exercise_index": status.get("exercise_index"),
            "exercise": status.get("exercise"),
            "mode": status.get("mode"),
            "safety_mode": self.safety_mode,
            "paused": self.paused,
            "stop_requested": self.stop_requested,
            "started_wall_s": self.started_wall_s,
            "rows": self.rows,
            "heartbeat_gap_max_s": self.heartbeat_gap_max_s,
            "heartbeat_scheduling": self.heartbeat_scheduling,
            "result": self.result,
            "error": self.error,
            "fit": self.fit,
        }


class RunManager:
    """Starts the runs of one console and follows them (module docstring).

    Args:
        db: the console's database (``rehabpm.sessions.Database``); the runner opens
            the same URL.
        python: the interpreter that runs the runner (default: this one).
    """

    def __init__(self, db: Any, *, python: str = sys.executable) -> None:
        self.db = db
        self.python = python
        self.folder = Path(db.data_dir) / "console_runs"
        self._lock = threading.RLock()
        self._run: _Run | None = None
        self._samples: deque = deque(maxlen=HISTORY_SAMPLES)
        self._seq = 0
        self._scenes: dict[tuple[str, str | None], SceneBuilder] = {}
        self._refusal: dict | None = None

    # -- starting ----------------------------------------------------------------------

    @property
    def active(self) -> bool:
        with self._lock:
            return self._run is not None and self._run.active

    def start_session(
        self,
        patient: str,
        program: str,
        *,
        operator: str,
        duration_s: float | None = None,
        seed: int | None = None,
        fit_to_patient: bool = False,
    ) -> dict:
        """Start ``program`` for ``patient``; returns :meth:`describe`'s dict.

        The program is checked against the patient first
        (:func:`rehabpm.sessions.fitting.program_fit`): one that does not fit is refused
        before any run starts, and :meth:`describe` then gives ``state`` "refused" and the
        ``refusal`` (the reason, the ranges, the fitting offered). ``fit_to_patient`` runs
        the fitting offered instead (the run's ``fit`` says what was scaled).

        Raises:
            RunBusyError: a run is going (in this console, or a runner of an earlier
                console is still alive).
            rehabpm.sessions.fitting.ProgramDoesNotFitError: the program does not fit the
                patient (and no fitting was asked for, or none is offered).
            rehabpm.sessions.SessionsError: an unknown patient or program.
        """
        from rehabpm.sessions.fitting import ProgramDoesNotFitError, program_fit
        from rehabpm.sessions.programs import get_program
        from rehabpm.sessions.settings import get_setting

        # The engineer's robot if set, else the program's (as run_session chooses).
        robot = get_setting(self.db, "robot") or get_program(self.db, program).robot
        self._refuse_if_busy()  # before the check: its planning holds the GIL for a while
        fit = program_fit(self.db, program, patient, robot=robot)
        fitted = fit_to_patient and fit.can_be_fitted
        if not fit.fits and not fitted:
            with self._lock:
                self._refusal = {
                    "state": RunState.REFUSED, "kind": "session", "patient": patient,
                    "program": program, "operator": operator, "robot": robot,
                    "refusal": fit.to_dict(), "error": None, "result": None, "fit": None,
                }  # fmt: skip
            raise ProgramDoesNotFitError(fit)
        args = ["session", "--patient", patient, "--program", program]
        if duration_s is not None:
            args += ["--duration", repr(float(duration_s))]
        if seed is not None:
            args += ["--seed", str(int(seed))]
        if fitted:
            args.append("--fit-to-patient")
        return self._start("session", patient, program, operator, robot, args,
                           fit=fit.to_dict() if fitted else None)  # fmt: skip

    def start_calibration(self, patient: str, *, operator: str) -> dict:
        """Start the range-of-motion calibration of ``patient`` (the robot compliant, the
        therapist moving the leg); the measured extremes come in the run's result."""
        robot = self.settings_robot()
        return self._start("calibration", patient, None, operator, robot, ["calibrate",
                           "--patient", patient])  # fmt: skip

    def settings_robot(self) -> str:
        """The robot the engineer's settings name (default ``upv_lab_config1``, the
        calibration's and the bundled programs')."""
        from rehabpm.sessions.settings import get_setting

        return get_setting(self.db, "robot") or DEFAULT_ROBOT

    def _refuse_if_busy(self) -> None:
        with self._lock:
            if self._run is not None and self._run.active:
                raise RunBusyError(
                    f"a {self._run.kind} of patient {self._run.patient} is going "
                    f"(runner pid {self._run.process.pid}); stop it first"
                )

    def _start(
        self, kind: str, patient: str, program: str | None, operator: str, robot: str,
        args: list[str], *, fit: dict | None = None,
    ) -> dict:  # fmt: skip
        from rehabpm.sessions.patients import get_patient

        with self._lock:
            self._refuse_if_busy()
            self._refuse_if_an_earlier_runner_lives()
            get_patient(self.db, patient)  # an unknown patient: SessionsError
            scene = self.scene_builder(robot, patient)
            self.folder.mkdir(parents=True, exist_ok=True)
            token = f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(4)}"
            spec_file = self.folder / f"{token}.spec.json"
            result_file = self.folder / f"{token}.result.json"
            log_file = self.folder / f"{token}.log"
            command = [
                self.python, "-m", "rehabpm.console.runner",
                "--spec-file", str(spec_file), "--result-file", str(result_file),
                "--operator", operator, *args,
            ]  # fmt: skip
            # The database's URL in the environment, not the command line: a server's URL
            # may hold a password, and every user sees command lines.
            env = {**os.environ, "PYTHONUNBUFFERED": "1", DB_ENV: self.db.url}
            with log_file.open("wb") as log:
                # Its own process session: a killed console does not take the run with it
                # (the run stops itself when the heartbeat stops). Its output goes to a
                # file, never to a pipe whose reader could die.
                process = subprocess.Popen(
                    command, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    start_new_session=True, env=env,
                )  # fmt: skip
            run = _Run(
                kind, patient, program, operator, robot, process, spec_file, result_file,
                log_file, scene, fit=fit,
            )  # fmt: skip
            self._run = run
            self._refusal = None
            self._samples.clear()
            threading.Thread(target=self._watch, args=(run,), name="console-watch",
                             daemon=True).start()  # fmt: skip
            threading.Thread(target=self._heartbeat, args=(run,), name="console-heartbeat",
                             daemon=True).start()  # fmt: skip
            return run.describe()

    def _refuse_if_an_earlier_runner_lives(self) -> None:
        from rehabpm.sessions.runner import recover_sessions

        recover_sessions(self.db)  # sessions whose runner died: "aborted"
        from sqlalchemy import select

        from rehabpm.sessions.models import SessionRecord
        from rehabpm.sessions.runner import SessionStatus

        with self.db.session() as session:
            running = session.scalars(
                select(SessionRecord).where(SessionRecord.status == SessionStatus.RUNNING.value)
            ).first()
        if running is not None:
            pid = (running.settings or {}).get("runner_pid")
            raise RunBusyError(
                f"session {running.id} is still running (runner pid {pid}, started by "
                "an earlier console); it stops by itself without this console's heartbeat"
            )

    def scene_builder(self, robot: str, patient: str | None) -> SceneBuilder:
        """The 3D view's geometry for ``robot`` with ``patient``'s leg (None: the robot
        alone); kept once made."""
        key = (robot, patient)
        with self._lock:
            builder = self._scenes.get(key)
        if builder is not None:
            return builder
        from rehabpm.geometry import robot_file
        from rehabpm.patient.loop import LegModel
        from rehabpm.robot import Robot

        robot_model = Robot.load(robot_file(robot))
        leg = None
        if patient is not None:
            from rehabpm.sessions.patients import patient_model

            leg = LegModel.default(patient_model(self.db, patient), robot_model)
        builder = SceneBuilder(robot_model, leg)
        with self._lock:
            if len(self._scenes) > 32:
                self._scenes.clear()
            self._scenes[key] = builder
        return builder

    # -- commands ------------------------------------------------------------------------

    def _channel(self) -> tuple[_Run, OperatorChannel]:
        with self._lock:
            run = self._run
        if run is None or not run.active:
            raise NoRunError("no run is going")
        if run.channel is None:
            raise NoRunError("the run is starting: its operator link is not there yet")
        return run, run.channel

    def pause(self, flag: bool) -> dict:
        """Pause (``True``) or resume the exercise: the reference brakes to rest and waits."""
        run, channel = self._channel()
        channel.pause(flag)
        run.paused = flag
        return run.describe()

    def end(self) -> dict:
        """Stop gracefully: the reference brakes to rest, the exercise and the session end
        (status "stopped"); no safety event."""
        run, channel = self._channel()
        channel.end()
        run.stop_requested = run.stop_requested or "end"
        return run.describe()

    def estop(self) -> float:
        """The stop button: a category 1 stop (``OPERATOR_STOP``), latched for the session.

        Returns the request's ``time.monotonic()`` (s).
        """
        run, channel = self._channel()
        requested = channel.stop()
        run.stop_requested = "estop"
        run.stop_requested_monotonic_s = requested
        return requested

    def close(self) -> None:
        """The console is shutting down: a controlled stop of a run that goes (the lost
        heartbeat would stop it too, by a protective stop held for 1 s)."""
        with self._lock:
            run = self._run
        if run is not None and run.active and run.channel is not None:
            run.channel.stop()
            run.stop_requested = "estop"

    # -- what the pages read -------------------------------------------------------------

    def describe(self) -> dict:
        """The current (or last) run: state, patient, program, exercise, safety mode,
        result; ``{"state": "idle"}`` before the first; after a session refused before
        start (and until the next run), ``{"state": "refused", "refusal": ...}``."""
        with self._lock:
            run, refusal = self._run, self._refusal
        if refusal is not None:
            return dict(refusal)
        return {"state": RunState.IDLE} if run is None else run.describe()

    def events(self) -> list[dict]:
        """The run's safety events so far (or the last run's), oldest first."""
        with self._lock:
            run = self._run
            if run is None:
                return []
            return sorted(run.events.values(), key=lambda e: e.get("wall_time_s") or 0.0)

    def live_message(self, after_seq: int, *, idle_scene: SceneBuilder | None = None) -> dict:
        """One message of the live feed: the samples after ``after_seq``, the latest values,
        the scene, the run's state and events (module docstring of :mod:`.app`).

        The scene is the run's robot and leg at the last pose the loop published (where a
        finished run left the robot too); before a run, or for another patient than the
        last run's, ``idle_scene`` (default: the settings' robot alone) at its home pose.
        """
        with self._lock:
            run = self._run
            seq = self._seq
            first = seq - len(self._samples) + 1  # the samples' numbers are consecutive
            samples = list(itertools.islice(self._samples, max(after_seq + 1 - first, 0), None))
            latest = self._samples[-1] if self._samples else None
        columns = list(zip(*samples, strict=True)) if samples else [[]] * 10
        message: dict[str, Any] = {
            "type": "live",
            "wall_time_s": time.time(),
            "seq": seq,
            "run": self.describe(),
            "samples": {
                "t": _rounded(columns[1], 3),
                "knee_deg": _rounded(columns[2], 2),
                "force_n": _rounded(columns[3], 2),
                "error_mm": _rounded(columns[6], 3),
            },
            "events": self.events(),
        }
        row = None if run is None else run.last_row
        idle_leg = None if idle_scene is None or idle_scene.leg is None else idle_scene.leg
        same_patient = idle_leg is None or (
            run is not None and idle_leg.patient.code == run.patient
        )
        if run is not None and (run.active or (row is not None and same_patient)):
            scene = run.scene.scene(None if row is None else row[_POSE])
        else:
            scene = (idle_scene or self.scene_builder(self.settings_robot(), None)).scene()
        message["scene"] = scene.to_json()
        if latest is not None and run is not None:
            message.update({
                "t": latest[1], "knee_deg": latest[2], "error_mm": latest[6],
                "force": {"norm_n": latest[3], "fx_n": latest[4], "fz_n": latest[5]},
                "effort": {"actual": latest[7], "target": latest[8], "unit": latest[9]},
            })  # fmt: skip
        return message

    # -- the threads ---------------------------------------------------------------------

    def _heartbeat(self, run: _Run) -> None:
        # A normal-class thread of a busy console waited up to 0.5 s for the CPU and the
        # GIL on this 2-CPU machine under load (the loop's timeout): SCHED_FIFO (below the
        # loop's priority, on any CPU) makes it run as soon as it wakes, when allowed.
        setup = RealtimeSetup(priority=HEARTBEAT_PRIORITY, cpu=None, lock_memory=False)
        run.heartbeat_scheduling = setup.apply_scheduling()["sched_fifo"]["detail"]
        last = None
        while not run.done.wait(HEARTBEAT_PERIOD_S):
            channel = run.channel
            if channel is not None:
                channel.heartbeat()
                now = time.monotonic()
                if last is not None:
                    run.heartbeat_gap_max_s = max(run.heartbeat_gap_max_s, now - last)
                last = now

    def _watch(self, run: _Run) -> None:
        try:
            channel = self._attach(run)
            if channel is not None:
                self._follow(run, channel)
        except Exception as exc:  # the run goes on or stops by itself; say what happened
            run.error = f"{exc.__class__.__name__}: {exc}"
        finally:
            self._finish(run)

    def _attach(self, run: _Run) -> OperatorChannel | None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not run.spec_file.is_file():
            if run.process.poll() is not None:
                run.error = f"the runner exited ({run.process.returncode}) before it started"
                return None
            if time.monotonic() > deadline:
                run.process.terminate()
                run.error = f"the runner made no operator link in {START_TIMEOUT_S:.0f} s"
                return None
            time.sleep(0.02)
        spec = json.loads(run.spec_file.read_text())
        channel = OperatorChannel.attach(spec["channel"])
        channel.heartbeat()  # no operator, no motion: the loop waits for this
        run.channel = channel
        return channel

    def _follow(self, run: _Run, channel: OperatorChannel) -> None:
        while True:
            exited = run.process.poll() is not None
            status = channel.read_status()
            if status is not None:
                run.status = {**run.status, **status}
                if status.get("state") in ("between", "finishing", "finished"):
                    run.state = RunState.BETWEEN
            events = channel.read_events()
            if events:
                index = run.status.get("exercise_index")
                with self._lock:
                    for event in events:
                        run.events[(index, event.get("code"), event.get("monotonic_ns"))] = event
            rows = channel.read_live()
            if rows.shape[0]:
                self._take(run, rows)
                run.last_row_monotonic_s = time.monotonic()
            elif (
                run.state in (RunState.RUNNING, RunState.PAUSED, RunState.STOPPING)
                and time.monotonic() - run.last_row_monotonic_s > LOOP_SILENT_S
            ):
                run.state = RunState.BETWEEN  # the loop ended; the runner stores its results
            if exited:
                return
            time.sleep(WATCH_PERIOD_S)

    def _take(self, run: _Run, rows: np.ndarray) -> None:
        t = rows[:, _COLUMN["time_s"]]
        knee_deg = np.degrees(rows[:, _COLUMN["knee"]])
        fx, fz = rows[:, _COLUMN["fx"]], rows[:, _COLUMN["fz"]]
        force_n = np.hypot(fx, fz)
        error_mm = 1000.0 * np.max(np.abs(rows[:, _Q_REF] - rows[:, _Q]), axis=1)
        plan = run.status.get("plan") or {}
        target = plan.get("target")
        if target is not None and np.linalg.norm(target) > 0.0:
            level = float(np.linalg.norm(target))
            effort = rows[:, _WRENCH] @ (np.asarray(target, dtype=float) / level)
            windows = np.asarray(plan.get("target_windows_s") or [], dtype=float).reshape(-1, 2)
            inside = np.zeros(t.size, dtype=bool)
            for lo, hi in windows:
                inside |= (t >= lo) & (t <= hi)
            asked = np.where(inside, level, 0.0)
            unit = "N m" if np.linalg.norm(np.asarray(target)[:3]) == 0.0 else "N"
        else:
            effort, asked, unit = force_n, np.full(t.size, np.nan), "N"
        last = rows[-1]
        with self._lock:
            for i in range(rows.shape[0]):
                self._seq += 1
                self._samples.append((
                    self._seq, float(t[i]), float(knee_deg[i]), float(force_n[i]),
                    float(fx[i]), float(fz[i]), float(error_mm[i]), float(effort[i]),
                    None if math.isnan(asked[i]) else float(asked[i]), unit,
                ))  # fmt: skip
            run.last_row = last
            run.rows += rows.shape[0]
            mode = SafetyMode(int(last[_COLUMN["mode"]]))
            run.safety_mode = mode.name
            run.paused = bool(last[_COLUMN["paused"]] > 0.5)
            if mode is not SafetyMode.RUN or run.stop_requested is not None:
                run.state = RunState.STOPPING
            elif run.paused:
                run.state = RunState.PAUSED
            else:
                run.state = RunState.RUNNING

    def _finish(self, run: _Run) -> None:
        try:
            run.process.wait(timeout=5.0 if run.error is None else 30.0)
        except subprocess.TimeoutExpired:
            pass
        if run.result_file.is_file():
            try:
                run.result = json.loads(run.result_file.read_text())
            except (OSError, ValueError) as exc:
                run.error = run.error or f"unreadable result: {exc}"
        if run.result and run.result.get("error"):
            run.error = run.error or run.result["error"]
        session_id = (run.result or {}).get("session_id") or run.status.get("session_id")
        if session_id is not None:
            stored = _session_events(self.db, int(session_id))
            if stored:  # the session's record of them replaces what the live block showed
                with self._lock:
                    run.events = {(i,): event for i, event in enumerate(stored)}
        if run.error is None and run.process.returncode not in (0, None):
            run.error = f"the runner exited with code {run.process.returncode}: " + _tail(
                run.log_file
            )
        channel, run.channel = run.channel, None
        if channel is not None:
            spec = channel.spec
            channel.close()
            if run.process.returncode is not None:
                # A runner that was killed could not unlink its shared memory (its resource
                # tracker usually does; one that ended normally did: nothing is left then).
                OperatorChannel.remove_segments(spec)
        if run.process.returncode not in (0, None):
            from rehabpm.sessions.runner import recover_sessions

            recover_sessions(self.db)  # its session, left "running": "aborted"
        from rehabpm.sessions.runner import SessionStatus

        if run.error:
            run.state = RunState.FAILED
        elif (run.result or {}).get("status") == SessionStatus.REFUSED:
            run.state = RunState.REFUSED  # refused before motion by the runner's own checks
        else:
            run.state = RunState.FINISHED
        run.done.set()


def _session_events(db: Any, session_id: int) -> list[dict]:
    """The session's safety events as the database holds them, in the live block's shape."""
    from sqlalchemy import select

    from rehabpm.sessions.models import SafetyEventRecord

    with db.session() as session:
        rows = session.scalars(
            select(SafetyEventRecord).where(SafetyEventRecord.session_id == session_id)
        ).all()
        return [
            {
                "code": row.code,
                "reaction": row.reaction,
                "stop_category": row.stop_category,
                "message": row.message,
                "time_s": row.time_s,
                "wall_time_s": None if row.wall_time is None else row.wall_time.timestamp(),
                "session_exercise_id": row.session_exercise_id,
            }
            for row in rows
        ]


def _rounded(values, digits: int) -> list:
    return [None if v is None or not math.isfinite(v) else round(v, digits) for v in values]


def _tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no log)"
    return " | ".join(text[-lines:])
