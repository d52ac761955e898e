"""``ExerciseReference``: continuous passive motion along a planned path, as a CPM device does it.

The exercise planner samples the path from the leg model (e.g. the knee from
30 to 70 degrees) into a table of poses ``(x, z, pitch, yaw)`` in ``{f}``,
uniform in the phase ``s`` in [0, 1]; the pose at ``s`` is the linear
interpolation of the table. This component moves ``s``:

1. **Settle**: hold ``s = 0`` for ``settle_s`` (the force sensor tares then).
2. **Repetitions**: each one is ``0 -> A_i -> 0``, with a pause of ``pause_s``
   at each end. The amplitude ``A_i`` widens linearly from ``warmup_start``
   (repetition 0) to 1 (repetition ``warmup_repetitions`` and after): the CPM
   warm-up, "start inside the limits and widen by a few degrees per cycle".
3. **End**: after the last repetition hold ``s = 0`` for ``end_hold_s``; then
   ``finished`` is True and the phase stays at 0.

**The phase profile** is trapezoidal in velocity, in discrete time (period
``T`` of the clock): with the per-cycle increment ``ds`` and ``u = a T^2``,
each cycle ``|ds|`` changes by at most ``u`` (the acceleration limit), never
exceeds ``speed T`` (the speed limit), and never exceeds the largest increment
from which maximal braking (``ds - u, ds - 2u, ...``) still stops exactly at
the target. That braking bound is the discrete form of
``v = min(speed, sqrt(2 a |remaining|))``: with ``n`` the largest integer such
that ``u n (n + 1) / 2 <= r``, it is ``r / (n + 1) + u n / 2``
(``~ T sqrt(2 a r)`` for ``r >> u``). So the target is reached exactly, with a
last increment of at most ``u``, and ``s`` never leaves [0, 1].

**Reverse on load** (``reverse_force_n``, as CPM devices do, a protection
against spasm): the load along the path is the generalised force of
``wrench_f`` (the patient's force on the footplate, ``{f}``) along the path's
unit tangent in ``(x, z, pitch l, yaw l)`` space, ``l = moment_arm_m``, with
the wrench components ``(Fx, Fz, My / l, Mz / l)``. When it opposes the motion
(its sign against ``ds``) by more than ``reverse_force_n``, the generator heads
back to the end that stroke came from: it brakes at the acceleration limit
from that very cycle (no step in velocity), turns, and moves there; after the
pause there it retries the interrupted stroke. The return itself is not
reversed again. Each reversal is counted (``reversals``) and its clock time
kept (``reversal_times_s``, preallocated for ``max_reversals``); the
``max_reversals``-th one ends the exercise: after its return the phase goes
to 0 and holds (``ended_by_load`` True).

**Hold** (input ``hold`` = 1, from the patient-safety component): brake at the
acceleration limit to rest and stay there; the program's timers (settle,
pauses) do not run meanwhile. When ``hold`` returns to 0 the program goes on
from where it stopped. **Pause** (input ``pause`` = 1, from the operator's console,
:class:`~rehabpm.components.operator.OperatorLink`) acts the same way; the two
are independent (either one holds).

The first cycle after start outputs ``s = 0``; cycle ``m`` outputs the state
after ``m`` steps, so the exercise lasts ``duration_s(properties, T)`` exactly.
Timers are counted in cycles: ``round(settle_s / T)`` and so on.

Per cycle: plain floats, the path table as lists (on 4 axes numpy's per-call
cost exceeds the arithmetic); one square root.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from rehabpm.components._common import NO_DATA, pose_port
from rehabpm.components.force_sensing import WRENCH_UNIT
from rehabpm.rt import Component, PortSpec
from rehabpm.schema import Finite4, NonNegative, Positive

__all__ = [
    "ExerciseReference",
    "ExerciseReferenceProperties",
    "exercise_duration_s",
    "sample_nominal",
]


class ExerciseReferenceProperties(BaseModel):
    """The CPM program (docs/safety.md, "The patient's safety", gives the clinical reasons)."""

    model_config = ConfigDict(extra="forbid")
    path: Annotated[list[Finite4], Field(min_length=2)]
    """Poses ``(x, z, pitch, yaw)`` in ``{f}`` (m, m, rad, rad), uniform in ``s``."""
    settle_s: NonNegative = 2.0
    repetitions: int = Field(5, ge=1)
    speed_per_s: Positive = 0.1
    """Phase speed (1/s): 0.1 moves the whole path in about 10 s."""
    acceleration_per_s2: Positive = 0.2
    pause_s: NonNegative = 1.0
    warmup_repetitions: int = Field(0, ge=0)
    warmup_start: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = 1.0
    reverse_force_n: Positive | None = None
    """``None``: reverse on load is off."""
    moment_arm_m: Positive = 0.1
    """Turns the rotations into lengths and the moments into forces for the load."""
    max_reversals: int = Field(10, ge=1)
    end_hold_s: NonNegative = 1.0


def _properties(properties: Mapping[str, Any] | BaseModel) -> ExerciseReferenceProperties:
    if isinstance(properties, ExerciseReferenceProperties):
        return properties
    if isinstance(properties, BaseModel):
        properties = properties.model_dump()
    return ExerciseReferenceProperties.model_validate(dict(properties))


def _amplitudes(p: ExerciseReferenceProperties) -> list[float]:
    """The far end ``A_i`` of each repetition: the warm-up widens linearly to 1."""
    w = p.warmup_repetitions
    start = p.warmup_start
    return [start + (1.0 - start) * min(i / w, 1.0) if w else 1.0 for i in range(p.repetitions)]


def _brake_step(r: float, u: float) -> float:
    """The largest increment from which maximal braking stops exactly ``r`` ahead."""
    if r <= 0.0:
        return 0.0
    x = r / u
    n = int((math.sqrt(1.0 + 8.0 * x) - 1.0) * 0.5)
    # The square root may round across an integer: the exact condition decides.
    if (n + 1) * (n + 2) * 0.5 <= x:
        n += 1
    elif n * (n + 1) * 0.5 > x:
        n -= 1
    return r / (n + 1) + u * n * 0.5


class _PhaseGenerator:
    """The program's state machine and the trapezoidal phase, one :meth:`step` per period."""

    __slots__ = (
        "delta",
        "ended_by_load",
        "finished",
        "k",
        "max_reversals",
        "n",
        "pause_n",
        "returning",
        "reversals",
        "s",
        "target",
        "targets",
        "u",
        "vmax",
        "wait",
        "waits",
    )

    def __init__(self, p: ExerciseReferenceProperties, period_s: float) -> None:
        T = period_s
        self.pause_n = round(p.pause_s / T)
        end_n = round(p.end_hold_s / T)
        self.targets: list[float] = []
        self.waits: list[int] = []
        for a in _amplitudes(p):
            self.targets += [a, 0.0]
            self.waits += [self.pause_n, self.pause_n]
        self.waits[-1] = end_n
        self.n = len(self.targets)
        self.u = p.acceleration_per_s2 * T * T
        self.vmax = p.speed_per_s * T
        self.max_reversals = p.max_reversals
        self.s = 0.0
        self.delta = 0.0
        """The last increment of ``s`` (per period)."""
        self.k = 0
        self.target = self.targets[0]
        self.wait = round(p.settle_s / T)
        self.returning = False
        self.reversals = 0
        self.finished = False
        self.ended_by_load = False

    def step(self, hold: bool) -> None:
        if hold:
            delta = self.delta
            if delta != 0.0:
                mag = abs(delta) - self.u
                # What rounding leaves of a speed braked to zero is zero.
                self.delta = 0.0 if mag <= 1e-9 * self.u else math.copysign(mag, delta)
                self.s = min(max(self.s + self.delta, 0.0), 1.0)
            return
        if self.wait:
            self.wait -= 1
            self.delta = 0.0
            if not self.wait and self.k == self.n:
                self.finished = True
            return
        if self.k == self.n:
            self.delta = 0.0
            self.finished = True
            return
        target, s = self.target, self.s
        R = target - s
        r = abs(R)
        d = 1.0 if R >= 0.0 else -1.0
        w = self.delta * d  # the present speed towards the target (negative: away)
        step = min(w + self.u, self.vmax, _brake_step(r, self.u))
        if step >= r:
            self.s = target
            self.delta = d * r
            self._arrive()
        else:
            self.delta = d * step
            self.s = min(max(s + self.delta, 0.0), 1.0)

    def _arrive(self) -> None:
        if self.returning:
            self.returning = False
            self.wait = self.pause_n
            if self.reversals >= self.max_reversals:
                self.ended_by_load = True
                if self.s == 0.0:
                    self.k = self.n
                    self.wait = self.waits[-1]
                    self.finished = not self.wait
                else:
                    self.k = self.n - 1
                    self.target = 0.0
            else:
                self.target = self.targets[self.k]  # retry the interrupted stroke
            return
        self.wait = self.waits[self.k]
        self.k += 1
        if self.k < self.n:
            self.target = self.targets[self.k]
        else:
            self.target = 0.0
            self.finished = not self.wait

    def reverse(self) -> bool:
        """Head back to the end the present stroke came from; ``False`` if not moving on one."""
        if (
            self.returning
            or self.delta == 0.0
            or self.k == self.n
            or self.reversals >= self.max_reversals
        ):
            return False
        self.returning = True
        self.target = self.targets[self.k - 1] if self.k > 0 else 0.0
        self.reversals += 1
        return True


def exercise_duration_s(
    properties: Mapping[str, Any] | BaseModel, period_s: float | None = None
) -> float:
    """The program's nominal duration (no reversals, no hold), s.

    ``period_s`` given: the generator run at that period, exactly the time of
    the first cycle at which ``finished`` is True (a 30-minute program at 1 ms
    takes about a second to count). ``None``: the continuous-time trapezoids
    (each stroke ``r / v + v / a``, or ``2 sqrt(r / a)`` when it never reaches
    ``v``), within a few periods per stroke of the discrete one.
    """
    p = _properties(properties)
    if period_s is not None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be a positive number, got {period_s}")
        gen = _PhaseGenerator(p, period_s)
        steps = 0
        step = gen.step
        while not gen.finished:
            step(False)
            steps += 1
        return steps * period_s
    v, a = p.speed_per_s, p.acceleration_per_s2
    total = p.settle_s + p.end_hold_s + p.pause_s * (2 * p.repetitions - 1)
    for r in _amplitudes(p):
        stroke = r / v + v / a if r >= v * v / a else 2.0 * math.sqrt(r / a)
        total += 2.0 * stroke
    return total


def sample_nominal(
    properties: Mapping[str, Any] | BaseModel, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The nominal reference off-line, by the same generator: ``(times (m,), poses (m, 4))``.

    ``times`` from 0 (the first cycle after start) to the program's duration,
    every ``period_s``; ``poses`` in ``{f}`` (m, m, rad, rad). For the planner's
    check against the robot's limits before motion.
    """
    p = _properties(properties)
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"period_s must be a positive number, got {period_s}")
    gen = _PhaseGenerator(p, period_s)
    phases = [0.0]
    while not gen.finished:
        gen.step(False)
        phases.append(gen.s)
    table = np.asarray(p.path, dtype=np.float64)
    grid = np.linspace(0.0, 1.0, len(table))
    s = np.asarray(phases)
    poses = np.stack([np.interp(s, grid, table[:, j]) for j in range(4)], axis=1)
    return np.arange(len(phases)) * period_s, poses


class ExerciseReference(Component):
    """The CPM reference: ``pose_ref`` (``{f}``), the phase ``s`` and the direction of motion."""

    inputs = (
        PortSpec(
            "wrench_f",
            (6,),
            unit=WRENCH_UNIT,
            required=False,
            doc="the patient's wrench on the footplate in {f}, for reverse on load",
        ),
        PortSpec("hold", (1,), required=False, doc="1: brake to rest and stay there"),
        PortSpec(
            "pause",
            (1,),
            required=False,
            doc="1: the operator paused: brake to rest, timers frozen; 0: go on",
        ),
    )
    outputs = (
        pose_port("pose_ref", "reference pose (x, z, pitch, yaw) in {f}"),
        PortSpec("phase", (1,), doc="s in [0, 1] along the path"),
        PortSpec("moving", (1,), doc="-1, 0, +1: the sign of ds/dt"),
    )
    Properties = ExerciseReferenceProperties
    requires = ("clock", "robot")

    duration_s = staticmethod(exercise_duration_s)
    sample_nominal = staticmethod(sample_nominal)

    def configure_hook(self) -> bool:
        p = self.properties
        self._clock = self.resources["clock"]
        self._T = self._clock.period_s
        path = [list(map(float, pose)) for pose in p.path]
        self._path = path
        self._segments = len(path) - 1
        # Per segment: the unit tangent in (x, z, pitch l, yaw l) times the generalised
        # force (Fx, Fz, My / l, Mz / l) is (dx Fx + dz Fz + dpitch My + dyaw Mz) / norm.
        l_m = p.moment_arm_m
        self._load_coefficients: list[tuple[float, float, float, float]] = []
        for a, b in itertools.pairwise(path):
            dx, dz, dp, dy = (b[j] - a[j] for j in range(4))
            norm = math.sqrt(dx * dx + dz * dz + (dp * l_m) ** 2 + (dy * l_m) ** 2)
            c = (dx / norm, dz / norm, dp / norm, dy / norm) if norm > 0.0 else (0.0,) * 4
            self._load_coefficients.append(c)
        self._reverse_n = p.reverse_force_n
        self._read_wrench = self.input("wrench_f").reader()
        self._read_hold = self.input("hold").reader()
        self._read_pause = self.input("pause").reader()
        self._out_pose = self.output("pose_ref")
        self._out_phase = self.output("phase")
        self._out_moving = self.output("moving")
        self._pose = [0.0] * 4
        self.reversal_times_s = [math.nan] * p.max_reversals
        """Clock times of the reversals (the first ``reversals`` entries)."""
        self._gen = _PhaseGenerator(p, self._T)
        return True

    def start_hook(self) -> bool:
        self._gen = _PhaseGenerator(self.properties, self._T)
        self.reversal_times_s[:] = [math.nan] * len(self.reversal_times_s)
        self._first = True
        self.last_load_n = 0.0
        return True

    @property
    def reversals(self) -> int:
        return self._gen.reversals

    @property
    def finished(self) -> bool:
        return self._gen.finished

    @property
    def ended_by_load(self) -> bool:
        """The exercise ended early: ``max_reversals`` reversals."""
        return self._gen.ended_by_load

    @property
    def phase_velocity_per_s(self) -> float:
        """``ds/dt`` over the last period (1/s)."""
        return self._gen.delta / self._T

    def update_hook(self) -> None:
        gen = self._gen
        if self._first:
            self._first = False
        else:
            fh, hold_value = self._read_hold()
            fp, pause_value = self._read_pause()
            hold = (fh is not NO_DATA and hold_value[0] > 0.5) or (
                fp is not NO_DATA and pause_value[0] > 0.5
            )
            if self._reverse_n is not None and not hold and gen.delta != 0.0:
                fw, wrench = self._read_wrench()
                if fw is not NO_DATA:
                    i = int(gen.s * self._segments)
                    if i >= self._segments:
                        i = self._segments - 1
                    cx, cz, cp, cy = self._load_coefficients[i]
                    load = cx * wrench[0] + cz * wrench[2] + cp * wrench[4] + cy * wrench[5]
                    self.last_load_n = float(load)
                    if load * gen.delta < 0.0 and abs(load) > self._reverse_n and gen.reverse():
                        self.reversal_times_s[gen.reversals - 1] = self._clock.now_s
            gen.step(hold)
        s = gen.s
        x = s * self._segments
        i = int(x)
        if i >= self._segments:
            i = self._segments - 1
        f = x - i
        a, b = self._path[i], self._path[i + 1]
        pose = self._pose
        for j in range(4):
            pose[j] = a[j] + f * (b[j] - a[j])
        self._out_pose.write(pose)
        self._out_phase.write([s])
        d = gen.delta
        self._out_moving.write([1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)])
