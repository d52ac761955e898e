"""The study's per-run metrics on synthetic signals whose answers are known by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rehabpm.study.metrics import (
    METRIC_KEYS,
    cartesian_rmse,
    command_high_frequency,
    integral_absolute_error,
    lags_s,
    run_metrics,
    total_variation,
    total_variation_of_effort,
)

RATE_HZ = 1000.0
T = np.arange(5000) / RATE_HZ  # 5 s at 1 kHz


def sines(t: np.ndarray, delay_s: np.ndarray) -> np.ndarray:
    """Four slow joint movements (0.5 Hz, 50 mm), each delayed by its ``delay_s``."""
    return 1.0 + 0.05 * np.sin(2 * math.pi * 0.5 * (t[:, None] - delay_s[None, :]))


def test_a_constant_error_gives_its_size_as_rmse_and_max_and_its_area_as_iae():
    offset = np.array([1e-3, -2e-3, 0.5e-3, 0.0])
    q_ref = sines(T, np.zeros(4))
    q = q_ref + offset
    u = np.zeros((T.size, 4))
    metrics = run_metrics(T, q_ref, q, u)
    np.testing.assert_allclose(metrics["rmse_m"], np.abs(offset), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(metrics["max_error_m"], np.abs(offset), rtol=1e-12, atol=1e-15)
    # 5000 samples of 1 ms each: 5 s times the error.
    np.testing.assert_allclose(metrics["iae_m_s"], 5.0 * np.abs(offset), rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(
        integral_absolute_error(T, q_ref, q), 5.0 * np.abs(offset), rtol=1e-9
    )


def test_a_sine_delayed_by_41_5_ms_has_that_lag_and_a_lead_the_opposite_sign():
    delay = np.array([0.0415, 0.0123, -0.020, 0.0])
    lags = lags_s(T, sines(T, np.zeros(4)), sines(T, delay))
    np.testing.assert_allclose(lags, delay, atol=2e-6)


def test_a_constant_column_has_no_lag():
    reference = sines(T, np.zeros(4))
    reference[:, 2] = 0.9
    lags = lags_s(T, reference, reference)
    assert lags[2] is None
    np.testing.assert_allclose([lags[0], lags[1], lags[3]], 0.0, atol=1e-9)


def test_a_square_command_has_two_amplitudes_per_transition_as_tvc_and_its_level_as_tve():
    amplitude = np.array([1.0, 2.5, 0.1, 4.0])
    half_period = 50  # samples: a 10 Hz square wave, 100 transitions in 5000 samples
    sign = np.where((np.arange(T.size) // half_period) % 2 == 0, 1.0, -1.0)
    u = sign[:, None] * amplitude[None, :]
    transitions = T.size // half_period - 1
    np.testing.assert_allclose(total_variation(u), 2 * amplitude * transitions, rtol=1e-12)
    np.testing.assert_allclose(total_variation_of_effort(T, u), amplitude * 5.0, rtol=1e-9)


def test_tvc_of_a_chattering_command_grows_by_twice_the_chatter_each_sample():
    u = np.zeros((1000, 4))
    u[:, 0] = 1.5 * (-1.0) ** np.arange(1000)
    assert total_variation(u)[0] == pytest.approx(3.0 * 999)
    assert total_variation(u)[1] == 0.0


def test_a_100_hz_tone_is_the_commands_power_above_50_hz():
    slow = np.sin(2 * math.pi * 5.0 * T)
    tone = 0.5 * np.sin(2 * math.pi * 100.0 * T)
    u = np.column_stack([slow + tone, tone, slow, 2.0 + slow])
    high = command_high_frequency(T, u)
    # Powers 1/2 and 1/8: the tone is 0.125 / 0.625 = 20 % of the first command.
    np.testing.assert_allclose(high["share"], [0.2, 1.0, 0.0, 0.0], atol=1e-6)
    # The tone's RMS is 0.5 / sqrt(2); a mean (2 V) is no power a smooth command lacks.
    np.testing.assert_allclose(
        high["rms"], [0.5 / math.sqrt(2), 0.5 / math.sqrt(2), 0, 0], atol=1e-5
    )


def test_a_command_sampled_at_100_hz_has_no_band_above_50_hz():
    t = np.arange(500) / 100.0
    high = command_high_frequency(t, np.ones((500, 4)))
    assert np.all(np.isnan(high["share"]))
    metrics = run_metrics(t, sines(t, np.zeros(4)), sines(t, np.zeros(4)), np.ones((500, 4)))
    assert metrics["hf_share"] == [None] * 4


def test_cartesian_rmse_is_in_mm_and_mrad_and_mean_centring_removes_an_offset():
    pose_ref = np.column_stack(
        [np.zeros(1000), np.full(1000, 0.91), np.zeros(1000), np.zeros(1000)]
    )
    wobble = np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)
    pose = pose_ref + np.column_stack(
        [6.59e-3 * wobble, 3.17e-3 + 0 * wobble, 0 * wobble, 5.51e-3 * wobble]
    )
    rmse = cartesian_rmse(pose_ref, pose)
    assert rmse == pytest.approx({"x_mm": 6.59, "z_mm": 3.17, "yaw_mrad": 5.51}, rel=1e-12)
    centred = cartesian_rmse(pose_ref, pose, mean_centred=True)
    assert centred == pytest.approx(
        {"x_mm": 6.59, "z_mm": 0.0, "yaw_mrad": 5.51}, rel=1e-12, abs=1e-9
    )


def test_run_metrics_has_the_study_json_keys_and_is_json_able():
    q_ref = sines(T, np.zeros(4))
    q = sines(T, np.full(4, 0.02))
    u = np.column_stack([np.sin(2 * math.pi * T)] * 4)
    poses = np.tile([-0.0326, 0.91, 0.096866, -0.040666], (T.size, 1))
    metrics = run_metrics(T, q_ref, q, u, pose_reference=poses, pose_measured=poses)
    for key in METRIC_KEYS:
        assert len(metrics[key]) == 4
    np.testing.assert_allclose(metrics["lag_s"], 0.02, atol=2e-6)
    assert metrics["cartesian_rmse"] == {"x_mm": 0.0, "z_mm": 0.0, "yaw_mrad": 0.0}
    assert json.loads(json.dumps(metrics)) == metrics


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t, r, q, u: (t, r, q[:-1], u), "shape mismatch"),
        (lambda t, r, q, u: (t, r[:, :3], q, u), "expected shape"),
        (
            lambda t, r, q, u: (t, r, np.where(np.arange(len(t))[:, None] == 7, np.nan, q), u),
            "row 7",
        ),
        (lambda t, r, q, u: (t[::-1], r, q, u), "increase strictly"),
        (lambda t, r, q, u: (t**2, r, q, u), "not uniform"),
        (lambda t, r, q, u: (t[:-1], r, q, u), "shape mismatch"),
    ],
)
def test_bad_inputs_are_refused_with_a_clear_message(change, message):
    t = T[:100]
    args = change(t, sines(t, np.zeros(4)), sines(t, np.zeros(4)), np.zeros((100, 4)))
    with pytest.raises(ValueError, match=message):
        run_metrics(*args)
