"""Analysis of runs: tracking errors, phase offsets (shift registration), Cartesian errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from rehabpm import analysis
from rehabpm.analysis import (
    PAPER_PHASE_OFFSET_S,
    PAPER_TABLE3,
    cartesian_errors,
    phase_offset,
    phase_offsets,
    phase_offsets_per_cycle,
    table3,
    tracking_errors,
)
from rehabpm.geometry import Geometry
from rehabpm.kinematics import JOINT_NAMES, Status, inverse, jacobian

RATE_HZ = 1000.0
DURATION_S = 10.0
DELAY_S = 0.0415  # 41.5 samples at 1 kHz: not a whole number of samples
TOLERANCE_S = 0.5e-3
T_S = np.arange(int(DURATION_S * RATE_HZ)) / RATE_HZ


def sinusoid(t: np.ndarray, frequency_hz: float) -> np.ndarray:
    """A joint-like reference: 0.7 m offset, 0.02 m amplitude."""
    return 0.7 + 0.02 * np.sin(2.0 * np.pi * frequency_hz * t)


def two_harmonics(t: np.ndarray) -> np.ndarray:
    """A non-sinusoidal periodic reference (period 2 s)."""
    w = 2.0 * np.pi * 0.5
    return 0.7 + 0.02 * np.sin(w * t) + 0.008 * np.sin(3.0 * w * t + 0.7)


# --------------------------------------------------------------------------- #
# Constants
# --------------------------------------------------------------------------- #


def test_paper_constants() -> None:
    assert JOINT_NAMES == ("q13", "q23", "q33", "q42")
    assert PAPER_PHASE_OFFSET_S == (0.0415, 0.0070)
    assert PAPER_TABLE3["movement_1"] == [-4.570e-5, -2.0528e-5, -2.8629e-5, 4.3646e-5]
    assert PAPER_TABLE3["movement_2"] == [-8.961e-5, -4.6443e-5, -1.082e-4, 3.343e-4]


# --------------------------------------------------------------------------- #
# Tracking errors
# --------------------------------------------------------------------------- #


def test_tracking_errors_constant_offsets_give_exact_means() -> None:
    rng = np.random.default_rng(3)
    reference = 0.7 + 0.02 * rng.standard_normal((500, 4))
    offsets = np.array([-4.570e-5, -2.0528e-5, -2.8629e-5, 4.3646e-5])
    result = tracking_errors(reference + offsets, reference)
    assert result["joints"] == list(JOINT_NAMES)
    assert result["samples"] == 500
    np.testing.assert_allclose(result["mean_error_m"], offsets, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(result["rms_error_m"], np.abs(offsets), rtol=1e-9)
    np.testing.assert_allclose(result["max_abs_error_m"], np.abs(offsets), rtol=1e-9)


def test_tracking_errors_sinusoidal_error_rms_and_max() -> None:
    t = np.arange(4000) / RATE_HZ  # 4 s: whole periods of 0.5, 1, 2 and 0.25 Hz
    amplitudes = np.array([1e-4, 2e-4, 5e-5, 3e-4])
    frequencies = np.array([0.5, 1.0, 2.0, 0.25])
    error = amplitudes * np.sin(2.0 * np.pi * frequencies * t[:, None])
    reference = np.broadcast_to(sinusoid(t, 0.5)[:, None], error.shape)
    result = tracking_errors(reference + error, reference)
    rms = np.array(result["rms_error_m"])
    np.testing.assert_allclose(rms, amplitudes / np.sqrt(2.0), rtol=1e-6)
    np.testing.assert_allclose(result["mean_error_m"], 0.0, atol=1e-12)
    np.testing.assert_allclose(result["max_abs_error_m"], amplitudes, rtol=1e-6)


def test_tracking_errors_sign_is_measured_minus_reference() -> None:
    reference = np.full((10, 4), 0.7)
    measured = reference + np.array([1e-3, -1e-3, 2e-3, 0.0])
    result = tracking_errors(measured, reference)
    assert result["mean_error_m"][0] == pytest.approx(1e-3)  # measured above: positive
    assert result["mean_error_m"][1] == pytest.approx(-1e-3)
    assert result["mean_error_m"][2] == pytest.approx(2e-3)
    assert result["mean_error_m"][3] == 0.0
    assert result["max_abs_error_m"][1] == pytest.approx(1e-3)


def test_tracking_errors_single_sample() -> None:
    result = tracking_errors([[0.8, 0.7, 0.7, 0.6]], [[0.7, 0.7, 0.7, 0.7]])
    np.testing.assert_allclose(result["mean_error_m"], [0.1, 0.0, 0.0, -0.1], atol=1e-15)
    assert result["samples"] == 1


@pytest.mark.parametrize(
    ("measured", "reference", "message"),
    [
        (np.zeros((5, 4)), np.zeros((6, 4)), "shape mismatch"),
        (np.zeros((5, 3)), np.zeros((5, 3)), r"expected shape \(n, 4\)"),
        (np.zeros((0, 4)), np.zeros((0, 4)), "at least 1 sample"),
    ],
)
def test_tracking_errors_rejects_bad_shapes(
    measured: np.ndarray, reference: np.ndarray, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        tracking_errors(measured, reference)


def test_tracking_errors_names_the_non_finite_row_and_column() -> None:
    measured = np.full((8, 4), 0.7)
    measured[5, 2] = np.nan
    with pytest.raises(ValueError, match=r"measured.*NaN.*row 5, column 2 \(q33\)"):
        tracking_errors(measured, np.full((8, 4), 0.7))
    reference = np.full((8, 4), 0.7)
    reference[0, 3] = np.inf
    with pytest.raises(ValueError, match=r"reference.*row 0, column 3 \(q42\)"):
        tracking_errors(np.full((8, 4), 0.7), reference)


# --------------------------------------------------------------------------- #
# Phase offset of one signal
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("frequency_hz", [0.5, 0.25])
def test_phase_offset_recovers_a_fractional_sample_delay(frequency_hz: float) -> None:
    reference = sinusoid(T_S, frequency_hz)
    measured = sinusoid(T_S - DELAY_S, frequency_hz)  # lags by 41.5 samples
    error = phase_offset(T_S, measured, reference) - DELAY_S
    assert abs(error) < TOLERANCE_S
    assert abs(error) < 1e-8  # measured: about 1e-10 s


@pytest.mark.parametrize(("frequency_hz", "bound_s"), [(0.5, 3e-5), (0.25, 5e-5)])
def test_phase_offset_with_noise(frequency_hz: float, bound_s: float) -> None:
    rng = np.random.default_rng(20240515)
    reference = sinusoid(T_S, frequency_hz)
    measured = sinusoid(T_S - DELAY_S, frequency_hz) + rng.normal(0.0, 2e-5, T_S.shape)
    error = phase_offset(T_S, measured, reference) - DELAY_S
    assert abs(error) < TOLERANCE_S
    # Expected scatter sigma / (sqrt(n) rms(x')): 4.5 us at 0.5 Hz, 9 us at 0.25 Hz.
    assert abs(error) < bound_s


def test_phase_offset_with_noise_is_unbiased_at_any_fraction() -> None:
    """Noise must not pull the minimum towards half-sample shifts (see phase_offset)."""
    rng = np.random.default_rng(11)
    reference = sinusoid(T_S, 0.5)
    for delay_s in (0.04125, 0.04150, 0.04170):  # fractions 0.25, 0.5, 0.7 of a sample
        errors = [
            phase_offset(
                T_S, sinusoid(T_S - delay_s, 0.5) + rng.normal(0, 2e-5, T_S.shape), reference
            )
            - delay_s
            for _ in range(6)
        ]
        # Six draws of scatter ~4.5 us: the mean is within ~2 us of zero when unbiased
        # (a sum over the samples instead of the continuous integral is off by ~66 us).
        assert abs(np.mean(errors)) < 1.5e-5


def test_phase_offset_negative_when_measured_leads() -> None:
    reference = sinusoid(T_S, 0.5)
    measured = sinusoid(T_S + DELAY_S, 0.5)
    offset = phase_offset(T_S, measured, reference)
    assert offset < 0.0
    assert abs(offset + DELAY_S) < 1e-8


def test_phase_offset_non_sinusoidal_signal() -> None:
    reference = two_harmonics(T_S)
    measured = two_harmonics(T_S - DELAY_S)
    error = phase_offset(T_S, measured, reference) - DELAY_S
    assert abs(error) < TOLERANCE_S
    assert abs(error) < 1e-8


def test_phase_offset_quantised_measurement() -> None:
    """Measured signal rounded to the encoder's 20 um counts (x1 mode, limbs 1-3)."""
    count_m = 20e-6
    reference = two_harmonics(T_S)
    measured = np.round(two_harmonics(T_S - DELAY_S) / count_m) * count_m
    error = phase_offset(T_S, measured, reference) - DELAY_S
    assert abs(error) < TOLERANCE_S
    assert abs(error) < 2e-5


def test_phase_offset_whole_sample_and_zero_delay() -> None:
    reference = sinusoid(T_S, 0.5)
    assert abs(phase_offset(T_S, reference, reference)) < 1e-9
    assert abs(phase_offset(T_S, sinusoid(T_S - 0.030, 0.5), reference) - 0.030) < 1e-8


def test_phase_offset_at_another_sampling_rate() -> None:
    t = np.arange(2000) * 0.01 + 3.0  # the lab's 10 ms period, not starting at zero
    reference = sinusoid(t, 0.25)
    error = phase_offset(t, sinusoid(t - DELAY_S, 0.25), reference) - DELAY_S
    assert abs(error) < 1e-6  # 4.15 samples: spline error O(h^4) at 100 Hz


def test_phase_offset_minimises_the_registration_cost() -> None:
    """The returned shift beats its neighbours on the cost it claims to minimise."""
    rng = np.random.default_rng(5)
    reference = two_harmonics(T_S)
    measured = two_harmonics(T_S - DELAY_S) + rng.normal(0.0, 2e-5, T_S.shape)
    best = phase_offset(T_S, measured, reference) * RATE_HZ  # samples
    knots = np.arange(T_S.size, dtype=float)
    spline = CubicSpline(knots, measured)
    spline_ref = CubicSpline(knots, reference)
    a, b = analysis._overlap(T_S.size, best - 1.0, best + 1.0)
    at_best = analysis._shift_cost(best, spline, spline_ref, a, b)
    for step in (-0.3, -0.01, 0.01, 0.3):
        assert at_best < analysis._shift_cost(best + step, spline, spline_ref, a, b)


def test_phase_offset_respects_max_lag() -> None:
    reference = sinusoid(T_S, 0.5)
    measured = sinusoid(T_S - 0.2, 0.5)
    assert abs(phase_offset(T_S, measured, reference) - 0.2) < 1e-8
    limited = phase_offset(T_S, measured, reference, max_lag_s=0.1)
    assert abs(limited) <= 0.1 + 1e-12
    assert limited == pytest.approx(0.1, abs=1e-6)  # the cost falls all the way to the bound


def test_phase_offset_rejects_non_uniform_time() -> None:
    reference = sinusoid(T_S, 0.5)
    t = T_S.copy()
    t[100] += 2e-4  # one late sample
    with pytest.raises(ValueError, match="not uniform"):
        phase_offset(t, reference, reference)
    t = T_S.copy()
    t[50] = t[49]
    with pytest.raises(ValueError, match="increase strictly"):
        phase_offset(t, reference, reference)


def test_phase_offset_rejects_shape_mismatch_and_nan() -> None:
    reference = sinusoid(T_S, 0.5)
    with pytest.raises(ValueError, match="shape mismatch"):
        phase_offset(T_S, reference[:-1], reference)
    with pytest.raises(ValueError, match="shape mismatch"):
        phase_offset(T_S[:-1], reference, reference)
    with pytest.raises(ValueError, match="1-D"):
        phase_offset(T_S, np.stack([reference, reference], axis=1), reference)
    measured = reference.copy()
    measured[1234] = np.nan
    with pytest.raises(ValueError, match=r"measured.*NaN.*row 1234"):
        phase_offset(T_S, measured, reference)


def test_phase_offset_rejects_constant_signal_and_bad_lag() -> None:
    reference = sinusoid(T_S, 0.5)
    with pytest.raises(ValueError, match="constant"):
        phase_offset(T_S, np.full(T_S.shape, 0.7), reference)
    with pytest.raises(ValueError, match="max_lag_s"):
        phase_offset(T_S, reference, reference, max_lag_s=0.0)


# --------------------------------------------------------------------------- #
# Four joints
# --------------------------------------------------------------------------- #

DELAYS_S = np.array([0.0415, 0.0345, 0.0487, 0.0382])  # about the paper's 41.5 ± 7.0 ms


def four_joints(t: np.ndarray, delays_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    reference = np.stack(
        [sinusoid(t, 0.5), sinusoid(t, 0.25), two_harmonics(t), 0.6 + (two_harmonics(t) - 0.7)],
        axis=1,
    )
    measured = np.stack(
        [
            sinusoid(t - delays_s[0], 0.5),
            sinusoid(t - delays_s[1], 0.25),
            two_harmonics(t - delays_s[2]),
            0.6 + (two_harmonics(t - delays_s[3]) - 0.7),
        ],
        axis=1,
    )
    return measured, reference


def test_phase_offsets_per_joint() -> None:
    rng = np.random.default_rng(8)
    measured, reference = four_joints(T_S, DELAYS_S)
    measured = measured + rng.normal(0.0, 2e-5, measured.shape)
    result = phase_offsets(T_S, measured, reference)
    assert result["joints"] == list(JOINT_NAMES)
    errors = np.array(result["per_joint"]) - DELAYS_S
    assert np.all(np.abs(errors) < TOLERANCE_S)
    assert np.all(np.abs(errors) < 5e-5)
    assert result["mean"] == pytest.approx(np.mean(result["per_joint"]), abs=1e-15)
    assert result["std"] == pytest.approx(np.std(result["per_joint"], ddof=1), abs=1e-15)
    assert result["mean"] == pytest.approx(np.mean(DELAYS_S), abs=3e-5)
    assert result["std"] == pytest.approx(np.std(DELAYS_S, ddof=1), abs=3e-5)


def test_phase_offsets_rejects_wrong_shapes() -> None:
    measured, reference = four_joints(T_S, DELAYS_S)
    with pytest.raises(ValueError, match=r"expected shape \(n, 4\)"):
        phase_offsets(T_S, measured[:, :3], reference[:, :3])
    with pytest.raises(ValueError, match="shape mismatch"):
        phase_offsets(T_S[:-5], measured, reference)
    bad = measured.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"row 7, column 1 \(q23\)"):
        phase_offsets(T_S, bad, reference)


def test_phase_offsets_per_cycle_periodic_signal() -> None:
    t = np.arange(10_700) / RATE_HZ  # 10.7 s: 5 whole cycles of 2 s, 0.7 s dropped
    rng = np.random.default_rng(13)
    measured, reference = four_joints(t, DELAYS_S)
    measured[:, [0, 2, 3]] += rng.normal(0.0, 2e-5, (t.size, 3))
    result = phase_offsets_per_cycle(t, measured, reference, period_s=2.0)
    assert result["cycles"] == 5
    per_cycle = np.array(result["per_cycle"])
    assert per_cycle.shape == (5, 4)
    errors = per_cycle - DELAYS_S
    assert np.all(np.abs(errors) < TOLERANCE_S)
    assert np.max(np.abs(errors[:, 1])) < 1e-7  # noise-free column (0.25 Hz, half a period)
    assert np.max(np.abs(errors)) < 1e-4
    np.testing.assert_allclose(result["per_joint_mean"], DELAYS_S, atol=5e-5)
    assert result["mean"] == pytest.approx(per_cycle.mean(), abs=1e-15)
    assert result["std"] == pytest.approx(np.std(per_cycle, ddof=1), abs=1e-15)


def test_phase_offsets_per_cycle_counts_whole_cycles_and_follows_a_drift() -> None:
    t = np.arange(8000) / RATE_HZ
    delays = np.array([0.030, 0.040, 0.050, 0.060])  # a delay that grows cycle by cycle
    reference = np.repeat(two_harmonics(t)[:, None], 4, axis=1)
    shift = delays[np.minimum((t // 2.0).astype(int), 3)]
    measured = np.repeat(two_harmonics(t - shift)[:, None], 4, axis=1)
    result = phase_offsets_per_cycle(t, measured, reference, period_s=2.0)
    assert result["cycles"] == 4
    per_cycle = np.array(result["per_cycle"])
    np.testing.assert_allclose(per_cycle, np.repeat(delays[:, None], 4, axis=1), atol=1e-6)
    with pytest.raises(ValueError, match="shorter than one period"):
        phase_offsets_per_cycle(t[:1999], measured[:1999], reference[:1999], period_s=2.0)
    with pytest.raises(ValueError, match="period_s"):
        phase_offsets_per_cycle(t, measured, reference, period_s=-1.0)


# --------------------------------------------------------------------------- #
# Cartesian errors
# --------------------------------------------------------------------------- #

HOME_BOX = (np.array([-0.02, 0.64, -0.05, -0.05]), np.array([0.05, 0.75, 0.08, 0.05]))


@pytest.fixture(scope="module")
def paper_run() -> tuple[Geometry, np.ndarray, np.ndarray]:
    g = Geometry.paper()
    rng = np.random.default_rng(42)
    low, high = HOME_BOX
    poses = low + (high - low) * rng.random((100, 4))
    result = inverse(g, poses)
    assert np.all(result.ok)
    return g, poses, result.q


def test_cartesian_errors_zero_offset(paper_run: tuple[Geometry, np.ndarray, np.ndarray]) -> None:
    g, poses, q = paper_run
    result = cartesian_errors(g, q, poses)
    assert result["names"] == ("x", "z", "pitch", "yaw")
    assert result["units"] == ("m", "m", "rad", "rad")
    assert result["pose_measured"].shape == (100, 4)
    assert result["converged_fraction"] == 1.0
    assert result["non_converged"] == 0
    assert np.max(np.abs(result["pose_measured"] - poses)) <= 1e-10
    assert max(result["max_abs_error"]) <= 1e-10
    assert max(np.abs(result["mean_error"])) <= 1e-10


def _linear_deviation(
    g: Geometry, poses: np.ndarray, q: np.ndarray, dq: np.ndarray
) -> tuple[np.ndarray, dict]:
    """Per-sample ``|e − J⁻¹ δq|∞ / |J⁻¹ δq|∞`` and the result, for ``q + δq``."""
    result = cartesian_errors(g, q + dq, poses)
    linear = np.linalg.solve(jacobian(g, poses), np.broadcast_to(dq, q.shape)[..., None])[..., 0]
    error = result["pose_measured"] - poses
    deviation = np.max(np.abs(error - linear), axis=1) / np.max(np.abs(linear), axis=1)
    return deviation, result | {"linear": linear}


def test_cartesian_errors_first_order_in_joint_offset(
    paper_run: tuple[Geometry, np.ndarray, np.ndarray],
) -> None:
    g, poses, q = paper_run
    dq = np.array([2.0, -1.5, 1.0, -3.0]) * 1e-8  # m
    deviation, result = _linear_deviation(g, poses, q, dq)
    assert result["converged_fraction"] == 1.0
    assert np.max(deviation) < 1e-3
    linear = result["linear"]
    np.testing.assert_allclose(
        result["mean_error"], linear.mean(axis=0), rtol=1e-3, atol=1e-3 * np.abs(linear).max()
    )
    np.testing.assert_allclose(result["rms_error"], np.sqrt(np.mean(linear**2, axis=0)), rtol=1e-3)
    # The deviation is the second-order term: it halves with the offset.
    half, _ = _linear_deviation(g, poses, q, dq / 2.0)
    ratio = np.max(deviation) / np.max(half)
    assert 1.8 < ratio < 2.2


def test_cartesian_errors_excludes_and_counts_non_converged(
    paper_run: tuple[Geometry, np.ndarray, np.ndarray],
) -> None:
    g, poses, q = paper_run
    dq = np.array([1e-6, 0.0, 0.0, 0.0])
    measured = q + dq
    measured[3] = np.nan  # a lost sample
    measured[10, 0] = 1.5  # outside the stroke
    result = cartesian_errors(g, measured, poses)
    assert result["non_converged"] == 2
    assert result["converged_fraction"] == pytest.approx(98 / 100)
    assert result["status"][3] == Status.NOT_FINITE
    assert result["status"][10] == Status.STROKE_LIMIT
    assert not result["converged"][3] and not result["converged"][10]
    assert np.all(np.isnan(result["pose_measured"][[3, 10]]))
    keep = np.setdiff1d(np.arange(100), [3, 10])
    clean = cartesian_errors(g, q[keep] + dq, poses[keep])
    np.testing.assert_allclose(result["mean_error"], clean["mean_error"], rtol=1e-12)
    np.testing.assert_allclose(result["max_abs_error"], clean["max_abs_error"], rtol=1e-12)


def test_cartesian_errors_rejects_bad_input(
    paper_run: tuple[Geometry, np.ndarray, np.ndarray],
) -> None:
    g, poses, q = paper_run
    with pytest.raises(ValueError, match="shape mismatch"):
        cartesian_errors(g, q[:-1], poses)
    bad = poses.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"pose_reference.*row 2, column 1 \(z\)"):
        cartesian_errors(g, q, bad)
    with pytest.raises(ValueError, match="converged for none"):
        cartesian_errors(g, np.full((3, 4), np.nan), poses[:3])


# --------------------------------------------------------------------------- #
# Table 3
# --------------------------------------------------------------------------- #


def test_table3_rows() -> None:
    ours = [-4.0e-5, -2.0e-5, -3.0e-5, 4.0e-5]
    reference = np.full((4, 4), 0.7)
    rows = table3({"movement_1": ours, "movement_2": tracking_errors(reference, reference)})
    assert len(rows) == 8
    assert [row["joint"] for row in rows[:4]] == list(JOINT_NAMES)
    assert rows[0]["movement"] == "movement_1"
    assert rows[0]["paper_m"] == -4.570e-5
    assert rows[0]["difference_m"] == pytest.approx(-4.0e-5 + 4.570e-5, abs=1e-18)
    assert rows[7]["paper_m"] == 3.343e-4
    assert rows[7]["measured_m"] == 0.0
    with pytest.raises(ValueError, match="unknown movement"):
        table3({"movement_3": ours})
    with pytest.raises(ValueError, match="4 mean errors"):
        table3({"movement_1": ours[:3]})
