"""``ExerciseReference``: the CPM phase profile, warm-up, pauses, reverse on load and hold."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cycle_cost import median_cost_ratio
from rehabpm.components.exercise_reference import ExerciseReference, sample_nominal
from rehabpm.robot import Robot
from rehabpm.rt import Clock, ComponentError, OutputPort, PortSpec
from rehabpm.rt.ports import LatestConnection

PERIOD_S = 1e-3
# A knee path: z and pitch move together (3 samples, uneven spacing in pose).
PATH = [[0.0, 0.70, 0.00, 0.0], [0.01, 0.72, 0.05, 0.0], [0.03, 0.73, 0.08, 0.01]]
BASE = {
    "path": PATH,
    "settle_s": 0.2,
    "repetitions": 3,
    "speed_per_s": 0.5,
    "acceleration_per_s2": 2.0,
    "pause_s": 0.1,
    "end_hold_s": 0.3,
}


@pytest.fixture(scope="module")
def robot() -> Robot:
    return Robot.paper()


class Bench:
    """The component with its optional inputs driven by the test, one cycle per ``step``."""

    def __init__(self, robot: Robot, period_s: float = PERIOD_S, **properties) -> None:
        self.clock = Clock(period_s)
        self.ref = ExerciseReference("exercise", {**BASE, **properties})
        self.inputs = {}
        for name, port in self.ref.input_ports.items():
            spec = port.spec
            source = OutputPort(PortSpec(name, spec.shape, spec.dtype, spec.unit), "test")
            port.connection = LatestConnection(source)
            self.inputs[name] = source
        assert self.ref.configure({"clock": self.clock, "robot": robot})
        assert self.ref.start()
        self.cycle = -1

    def step(self, wrench=None, hold=None) -> float:
        self.cycle += 1
        self.clock.now_s = self.cycle * self.clock.period_s
        if wrench is not None:
            self.inputs["wrench_f"].write(wrench)
        if hold is not None:
            self.inputs["hold"].write([hold])
        self.ref.update()
        return float(self.ref.output("phase").value[0])

    def run(self, cycles: int, **inputs) -> tuple[np.ndarray, np.ndarray]:
        """Phases and ``ds/dt`` of ``cycles`` cycles."""
        s, v = np.empty(cycles), np.empty(cycles)
        for k in range(cycles):
            s[k] = self.step(**inputs)
            v[k] = self.ref.phase_velocity_per_s
        return s, v


def run_to_end(bench: Bench, limit: int = 10**6) -> tuple[np.ndarray, np.ndarray]:
    s, v = [], []
    for _ in range(limit):
        s.append(bench.step())
        v.append(bench.ref.phase_velocity_per_s)
        if bench.ref.finished:
            return np.array(s), np.array(v)
    raise AssertionError("never finished")


def strokes(s: np.ndarray) -> list[tuple[int, int, float]]:
    """Each interval of motion: (first cycle, last cycle, the phase where it stopped).

    A stop is two cycles or more at one phase (a turn can pass through one zero step)."""
    moving = np.diff(s) != 0.0
    out, start = [], None
    for k, m in enumerate(moving):
        if m and start is None:
            start = k
        if not m and start is not None and (k + 1 == len(moving) or not moving[k + 1]):
            out.append((start, k, float(s[k])))
            start = None
    return out


def test_the_profile_keeps_speed_and_acceleration_and_stops_exactly_at_each_end(robot):
    bench = Bench(robot)
    s, v = run_to_end(bench)
    T, a, vmax = PERIOD_S, BASE["acceleration_per_s2"], BASE["speed_per_s"]
    ds = np.diff(np.concatenate([[0.0], s]))
    np.testing.assert_allclose(ds / T, v, atol=1e-9)  # the reported speed is the motion
    assert np.max(np.abs(v)) <= vmax + 1e-9
    assert np.max(np.abs(v)) >= vmax - 1e-9  # a stroke of 1 at 0.5/s, 2/s^2 cruises
    dv = np.diff(np.concatenate([[0.0], v, [0.0]]))
    assert np.max(np.abs(dv)) / T <= a + 1e-9
    assert s.min() == 0.0 and s.max() == 1.0  # never beyond [0, 1]
    ends = [end for _, _, end in strokes(s)]
    assert ends == [1.0, 0.0] * 3  # each end reached exactly (no rounding left)
    assert s[-1] == 0.0 and bench.ref.finished


def test_settle_pauses_and_end_hold_last_their_cycles(robot):
    bench = Bench(robot)
    s, _ = run_to_end(bench)
    runs = strokes(s)
    assert runs[0][0] == round(0.2 / PERIOD_S)  # settle: 200 cycles at s = 0 before motion
    for (_, stop, _), (start, _, _) in itertools.pairwise(runs):
        assert start - stop == round(0.1 / PERIOD_S)  # each pause: 100 cycles at rest
    assert len(s) - 1 - runs[-1][1] == round(0.3 / PERIOD_S)  # the end hold


def test_duration_equals_the_simulated_time_and_the_continuous_formula(robot):
    bench = Bench(robot)
    s, _ = run_to_end(bench)
    simulated = (len(s) - 1) * PERIOD_S  # the first cycle is t = 0
    assert ExerciseReference.duration_s(BASE, PERIOD_S) == pytest.approx(simulated, abs=1e-9)
    # Continuous trapezoids: 0.2 + 5 x 0.1 + 0.3 + 6 x (1 / 0.5 + 0.5 / 2) = 14.5 s.
    assert ExerciseReference.duration_s(BASE) == pytest.approx(14.5, abs=1e-12)
    assert abs(ExerciseReference.duration_s(BASE) - simulated) <= 6 * 2 * PERIOD_S
    times, poses = sample_nominal(BASE, PERIOD_S)
    assert times[-1] == pytest.approx(simulated, abs=1e-9)
    # The same generator: the off-line poses are the component's phase through the table.
    grid = np.linspace(0.0, 1.0, 3)
    expected = np.stack([np.interp(s, grid, np.array(PATH)[:, j]) for j in range(4)], axis=1)
    np.testing.assert_allclose(poses, expected, atol=1e-15)


def test_the_warm_up_widens_linearly_per_repetition(robot):
    bench = Bench(robot, repetitions=5, warmup_repetitions=3, warmup_start=0.4)
    s, v = run_to_end(bench)
    tops = [end for _, _, end in strokes(s)][0::2]
    np.testing.assert_allclose(tops, [0.4, 0.6, 0.8, 1.0, 1.0], atol=1e-15)
    assert np.max(np.abs(np.diff(v))) / PERIOD_S <= 2.0 + 1e-9
    assert ExerciseReference.duration_s(bench.ref.properties, PERIOD_S) == pytest.approx(
        (len(s) - 1) * PERIOD_S, abs=1e-9
    )


def test_a_stroke_shorter_than_the_ramps_is_a_triangle_that_still_ends_exactly(robot):
    bench = Bench(robot, repetitions=1, warmup_repetitions=1, warmup_start=0.01, speed_per_s=1.0)
    s, v = run_to_end(bench)
    assert [end for _, _, end in strokes(s)] == [0.01, 0.0]
    peak = np.max(v)
    # A triangle: sqrt(2 a r / 2) = sqrt(a r) = 0.1414/s at mid-stroke (a = 2, r = 0.01).
    assert math.sqrt(0.02) - 2.0 * 2.0 * PERIOD_S <= peak <= math.sqrt(0.02) + 1e-9
    assert np.max(np.abs(np.diff(v))) / PERIOD_S <= 2.0 + 1e-9


def test_pose_is_the_linear_interpolation_of_the_table(robot):
    bench = Bench(robot)
    for _ in range(1000):
        s = bench.step()
    assert 0.25 < s < 0.75
    x = s * 2
    i = int(x)
    expected = np.array(PATH[i]) + (x - i) * (np.array(PATH[i + 1]) - np.array(PATH[i]))
    np.testing.assert_allclose(bench.ref.output("pose_ref").value, expected, atol=1e-15)
    assert bench.ref.output("moving").value[0] == 1.0


def _load_along_path(load_n: float, segment: int) -> list[float]:
    """A wrench whose generalised force along the segment's unit tangent is ``load_n``."""
    a, b = np.array(PATH[segment]), np.array(PATH[segment + 1])
    arm = 0.1
    d = b - a
    t = np.array([d[0], d[1], d[2] * arm, d[3] * arm])
    t /= np.linalg.norm(t)
    g = load_n * t  # (Fx, Fz, My / arm, Mz / arm)
    return [g[0], 0.0, g[1], 0.0, g[2] * arm, g[3] * arm]


def test_a_load_against_the_motion_reverses_at_once_without_a_velocity_step(robot):
    bench = Bench(robot, reverse_force_n=30.0)
    quiet = [0.0] * 6
    bench.run(600, wrench=quiet)  # settle (200) and 400 cycles up: cruising at 0.5/s
    v_before = bench.ref.phase_velocity_per_s
    assert v_before == pytest.approx(0.5, abs=1e-12)
    segment = int(bench.ref.output("phase").value[0] * 2)
    push = _load_along_path(-31.0, segment)  # against +s, above 30 N
    _, v1 = bench.run(1, wrench=push)
    assert bench.ref.reversals == 1
    assert bench.ref.reversal_times_s[0] == pytest.approx(600 * PERIOD_S)
    assert v1[0] == pytest.approx(v_before - 2.0 * PERIOD_S, abs=1e-12)  # braking this cycle
    v = list(v1)
    while bench.step(wrench=push) > 0.0:  # the push goes on (ForceSensing holds its last value)
        v.append(bench.ref.phase_velocity_per_s)
    assert np.max(np.abs(np.diff(v))) / PERIOD_S <= 2.0 + 1e-9
    # It turned and went back to 0 (the end it came from); the return was not reversed again.
    assert min(v) < 0.0 and bench.ref.reversals == 1
    # The retried stroke meets the same push: reversed again at each try, until the
    # tenth (max_reversals) ends the exercise.
    s, _ = run_to_end(bench)
    assert bench.ref.reversals == 10 and bench.ref.ended_by_load and s[-1] == 0.0
    assert np.all(np.diff(bench.ref.reversal_times_s) > 0.0)


def test_a_load_below_the_threshold_or_along_the_motion_changes_nothing(robot):
    plain, loaded = Bench(robot), Bench(robot, reverse_force_n=30.0)
    s0, _ = plain.run(3000)
    s1 = np.empty(3000)
    for k in range(3000):
        seg = min(int(loaded.ref.output("phase").value[0] * 2), 1)
        load = -29.0 if k % 2 else 500.0 * (1 if loaded.ref.phase_velocity_per_s > 0 else -1)
        s1[k] = loaded.step(wrench=_load_along_path(load, seg))
    np.testing.assert_array_equal(s0, s1)
    assert loaded.ref.reversals == 0


def test_a_reversal_on_the_way_down_returns_up_and_retries_the_stroke(robot):
    bench = Bench(robot, repetitions=1, reverse_force_n=30.0)
    s, _ = bench.run(200 + 2250 + 100 + 500)  # settle, up, pause, 0.5 s down
    assert bench.ref.phase_velocity_per_s < 0.0
    push = _load_along_path(+40.0, 1)  # along +s: against the downward motion
    bench.run(1, wrench=push)
    bench.run(1, wrench=[0.0] * 6)  # the patient lets go
    rest, _ = run_to_end(bench)
    assert bench.ref.reversals == 1
    assert [end for _, _, end in strokes(np.concatenate([s, rest]))] == [1.0, 1.0, 0.0]


def test_max_reversals_ends_the_exercise_at_zero(robot):
    bench = Bench(robot, repetitions=3, reverse_force_n=30.0, max_reversals=1)
    s0, _ = bench.run(600)
    bench.run(1, wrench=_load_along_path(-50.0, 0))
    s, _ = run_to_end(bench)
    assert bench.ref.ended_by_load and bench.ref.reversals == 1
    peak = int(np.argmax(s))
    assert s[peak] <= s0[-1] + 0.5**2 / (2 * 2.0) + 1e-9  # braking distance v^2 / 2a
    assert np.all(np.diff(s[peak:]) <= 0.0) and s[-1] == 0.0  # back to 0, then no more strokes
    assert len(s) - 1 - strokes(s)[-1][1] == round(0.3 / PERIOD_S)  # then the end hold


def test_hold_brakes_to_rest_within_the_limit_and_resumes(robot):
    bench = Bench(robot)
    bench.run(600)
    s_held, v = bench.run(500, hold=1.0)
    assert v[0] == pytest.approx(0.5 - 2.0 * PERIOD_S, abs=1e-12)
    stop = int(np.argmax(v == 0.0))
    assert stop == 249  # 0.5 / 2 = 0.25 s of braking
    assert np.all(s_held[stop:] == s_held[stop])  # stays
    assert np.max(np.abs(np.diff(v))) / PERIOD_S <= 2.0 + 1e-9
    s, v = bench.run(3000, hold=0.0)
    assert np.max(np.abs(np.diff(v))) / PERIOD_S <= 2.0 + 1e-9
    assert s.max() == 1.0  # the program went on to its end


def test_timers_do_not_run_while_held(robot):
    bench = Bench(robot)
    s, _ = bench.run(1000, hold=1.0)  # the whole time in the settle, held
    assert np.all(s == 0.0)
    s, _ = bench.run(201, hold=0.0)
    assert np.all(s[:200] == 0.0) and s[200] > 0.0  # the 200 settle cycles start now


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"path": [[0.0, 0.7, 0.0, 0.0]]}, "path"),
        ({"path": [[0.0, 0.7, 0.0, 0.0], [0.0, math.nan, 0.0, 0.0]]}, "path.1.1"),
        ({"path": [[0.0, 0.7, 0.0], [0.0, 0.7, 0.0]]}, "path.0"),
        ({"repetitions": 0}, "repetitions"),
        ({"speed_per_s": 0.0}, "speed_per_s"),
        ({"acceleration_per_s2": -1.0}, "acceleration_per_s2"),
        ({"pause_s": -0.1}, "pause_s"),
        ({"warmup_start": 0.0}, "warmup_start"),
        ({"warmup_start": 1.5}, "warmup_start"),
        ({"warmup_repetitions": -1}, "warmup_repetitions"),
        ({"reverse_force_n": 0.0}, "reverse_force_n"),
        ({"moment_arm_m": 0.0}, "moment_arm_m"),
        ({"unknown": 1}, "unknown"),
    ],
)
def test_bad_properties_are_refused_with_the_key(change, key):
    with pytest.raises(ComponentError) as info:
        ExerciseReference("exercise", {**BASE, **change})
    assert any(".".join(map(str, e["loc"])) == key for e in info.value.validation.errors())
    assert key.split(".")[0] in str(info.value)


def test_the_cycle_is_cheap(robot):
    bench = Bench(robot, reverse_force_n=30.0)
    bench.inputs["wrench_f"].write([1.0, 0.0, 2.0, 0.0, 0.1, 0.0])
    bench.inputs["hold"].write([0.0])
    bench.run(300)
    ratio = median_cost_ratio(bench.ref.update, robot)
    # Measured 1.33 times inverse on one pose (about 5 us); the bound keeps the old
    # 5x margin (50 us over a measured 10 us) for shared CI.
    assert ratio < 6.5, ratio
