"""Per-run metrics of the controller study (issue 16, section 4; docs/study.md).

Pure functions (numpy/scipy, no I/O, no state) reducing one run to the
numbers of the lab's protocol (Scaglia et al. 2025, CC BY 4.0): per joint
RMSE, MaxError, IAE, TVE, TVC; the Cartesian RMSE of x, z and yaw; the lag;
and the command's smoothness as the share of its power above 50 Hz.

Inputs, every one checked at the boundary (shape, finite values, strictly
increasing uniform time):

- ``t_s``: ``(n,)`` sample times, s, uniform step ``h`` (``n >= 4``);
- ``q_ref_m``, ``q_m``: ``(n, 4)`` reference and measured joints
  ``(q13, q23, q33, q42)``, m;
- ``u_v``: ``(n, 4)`` command per joint (the controller's output, V);
- poses: ``(n, 4)`` ``(x, z, pitch, yaw)``, m and rad.

Sign conventions are those of :mod:`rehabpm.analysis`: an error is
measured − reference; a lag is positive when the measured signal lags the
reference (``q(t) ≈ q_ref(t − lag)``).
"""

from __future__ import annotations

import math

import numpy as np

from rehabpm.analysis import checked_samples, phase_offset, tracking_errors, uniform_time_step
from rehabpm.kinematics import JOINT_NAMES, POSE_NAMES

__all__ = [
    "METRIC_KEYS",
    "SMOOTHNESS_CUTOFF_HZ",
    "cartesian_rmse",
    "command_high_frequency",
    "integral_absolute_error",
    "lags_s",
    "run_metrics",
    "total_variation",
    "total_variation_of_effort",
]

METRIC_KEYS = ("rmse_m", "max_error_m", "iae_m_s", "tve", "tvc")
"""The per-joint metrics of ``study.json`` (issue 16, section 4), each a list of 4."""
SMOOTHNESS_CUTOFF_HZ = 50.0
"""The command's power above this frequency is its "chatter" (issue 16, section 3)."""
WELCH_SEGMENT_S = 1.0
"""Length of a Welch segment, s: 1 Hz resolution, so a 50 Hz cutoff falls between
bins far from the slow content of a rehabilitation movement (0.13-0.5 Hz)."""


def _joints(values: object, what: str) -> np.ndarray:
    return checked_samples(values, what, JOINT_NAMES)


def _same_n(t_s: object, *arrays: tuple[np.ndarray, str]) -> float:
    """The uniform step of ``t_s`` after checking every array has its ``n`` rows."""
    n = arrays[0][0].shape[0]
    for array, what in arrays[1:]:
        if array.shape != arrays[0][0].shape:
            raise ValueError(
                f"shape mismatch: {what} has shape {array.shape}, "
                f"{arrays[0][1]} {arrays[0][0].shape}"
            )
    return uniform_time_step(t_s, n)


def integral_absolute_error(t_s: object, q_ref_m: object, q_m: object) -> np.ndarray:
    """IAE per joint, ``sum_k |q_k − q_ref_k| h`` (m s), shape ``(4,)``.

    The lab's definition (a rectangle sum over the samples, ``h`` the step).
    """
    q_ref = _joints(q_ref_m, "integral_absolute_error: q_ref_m")
    q = _joints(q_m, "integral_absolute_error: q_m")
    step = _same_n(t_s, (q_ref, "q_ref_m"), (q, "q_m"))
    return np.sum(np.abs(q - q_ref), axis=0) * step


def total_variation_of_effort(t_s: object, u_v: object) -> np.ndarray:
    """TVE per joint, ``sum_k |u_k| h`` (V s for a command in V), shape ``(4,)``."""
    u = _joints(u_v, "total_variation_of_effort: u_v")
    step = _same_n(t_s, (u, "u_v"))
    return np.sum(np.abs(u), axis=0) * step


def total_variation(u_v: object) -> np.ndarray:
    """TVC per joint, ``sum_{k>=1} |u_k − u_{k−1}|`` (V for a command in V), ``(4,)``.

    Independent of the sampling step: a command sampled faster with the same
    steps has the same TVC; a chattering one (every sample alternating by
    ``2a``) gains ``2a`` per sample.
    """
    u = _joints(u_v, "total_variation: u_v")
    return np.sum(np.abs(np.diff(u, axis=0)), axis=0)


def cartesian_rmse(
    pose_reference: object, pose_measured: object, *, mean_centred: bool = False
) -> dict[str, float]:
    """RMSE of the platform's ``x``, ``z`` (mm) and ``yaw`` (mrad), measured − reference.

    Args:
        pose_reference, pose_measured: ``(n, 4)`` poses ``(x, z, pitch, yaw)``, m and
            rad, sample by sample (synchronise them first: :func:`lags_s`).
        mean_centred: subtract each error's mean first, as the lab did with its
            motion capture (whose frame is offset from the robot's); the result is
            then the error's standard deviation (``ddof = 0``).

    Returns:
        ``{"x_mm", "z_mm", "yaw_mrad"}``.
    """
    ref = checked_samples(pose_reference, "cartesian_rmse: pose_reference", POSE_NAMES)
    pose = checked_samples(pose_measured, "cartesian_rmse: pose_measured", POSE_NAMES)
    if ref.shape != pose.shape:
        raise ValueError(
            f"shape mismatch: pose_measured has shape {pose.shape}, pose_reference {ref.shape}"
        )
    error = pose - ref
    if mean_centred:
        error = error - np.mean(error, axis=0)
    rms = np.sqrt(np.mean(error * error, axis=0))
    x, z, yaw = (POSE_NAMES.index(name) for name in ("x", "z", "yaw"))
    return {
        "x_mm": float(rms[x] * 1e3),
        "z_mm": float(rms[z] * 1e3),
        "yaw_mrad": float(rms[yaw] * 1e3),
    }


def lags_s(
    t_s: object, reference: object, measured: object, *, max_lag_s: float = 0.5
) -> list[float | None]:
    """Lag of each column of ``measured`` behind ``reference``, s (``(n, 4)`` each).

    :func:`rehabpm.analysis.phase_offset`: the peak of the cross-correlation
    (mean removed) within ``±max_lag_s``, refined to sub-sample precision by shift
    registration. Positive when the measured signal lags: ``x(t) ≈ x_ref(t − lag)``.
    A column whose reference or measurement is constant has no lag: ``None``.
    """
    ref = checked_samples(reference, "lags_s: reference", ("0", "1", "2", "3"))
    x = checked_samples(measured, "lags_s: measured", ("0", "1", "2", "3"))
    if ref.shape != x.shape:
        raise ValueError(f"shape mismatch: measured has shape {x.shape}, reference {ref.shape}")
    uniform_time_step(t_s, ref.shape[0])
    lags: list[float | None] = []
    for j in range(ref.shape[1]):
        if np.ptp(ref[:, j]) == 0.0 or np.ptp(x[:, j]) == 0.0:
            lags.append(None)
        else:
            lags.append(phase_offset(t_s, x[:, j], ref[:, j], max_lag_s=max_lag_s))
    return lags


def command_high_frequency(
    t_s: object,
    u_v: object,
    *,
    cutoff_hz: float = SMOOTHNESS_CUTOFF_HZ,
    segment_s: float = WELCH_SEGMENT_S,
) -> dict[str, np.ndarray]:
    """The command's power above ``cutoff_hz``: its share and its RMS, per joint.

    Welch's power spectral density (``scipy.signal.welch``: Hann window, segments of
    ``segment_s`` or the whole record if shorter, half overlap, each segment's mean
    removed). The share is ``sum_{f > cutoff} P(f) / sum_f P(f)`` of the command's
    *fluctuation* (the mean is not power a smooth command lacks); the RMS is
    ``sqrt(sum_{f > cutoff} P(f) df)`` in the command's unit.

    A command with no fluctuation has share 0. When ``cutoff_hz`` is at or above
    the Nyquist frequency (a command recorded at 100 Hz and a 50 Hz cutoff) the
    band is empty and both are NaN: record the command at the plant's rate to
    see what the amplifier receives.

    Returns:
        ``{"share": (4,), "rms": (4,)}``.
    """
    from scipy.signal import welch  # scipy loads in about a second; only this needs it

    u = _joints(u_v, "command_high_frequency: u_v")
    step = _same_n(t_s, (u, "u_v"))
    if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
        raise ValueError(f"command_high_frequency: cutoff_hz must be positive, got {cutoff_hz}")
    if not (math.isfinite(segment_s) and segment_s > 0.0):
        raise ValueError(f"command_high_frequency: segment_s must be positive, got {segment_s}")
    rate_hz = 1.0 / step
    if cutoff_hz >= rate_hz / 2.0:
        nan = np.full(u.shape[1], np.nan)
        return {"share": nan, "rms": nan.copy()}
    segment = min(u.shape[0], max(4, round(segment_s * rate_hz)))
    f, psd = welch(u, fs=rate_hz, nperseg=segment, detrend="constant", axis=0)
    df = f[1] - f[0]
    above = np.sum(psd[f > cutoff_hz], axis=0)
    total = np.sum(psd, axis=0)
    share = np.divide(above, total, out=np.zeros_like(total), where=total > 0.0)
    return {"share": share, "rms": np.sqrt(above * df)}


def _listed(values: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(v) else float(v) for v in np.asarray(values, dtype=float)]


def run_metrics(
    t_s: object,
    q_ref_m: object,
    q_m: object,
    u_v: object,
    *,
    pose_reference: object = None,
    pose_measured: object = None,
    max_lag_s: float = 0.5,
    cutoff_hz: float = SMOOTHNESS_CUTOFF_HZ,
) -> dict:
    """Every metric of one run, as ``study.json``'s ``metrics`` (plain, JSON-able).

    Returns:
        ``rmse_m``, ``max_error_m`` (max ``|e|``), ``iae_m_s``, ``tve``, ``tvc``,
        ``lag_s`` (joints, s, positive: measured lags), ``hf_share`` and ``hf_rms``
        (the command above ``cutoff_hz``; ``None`` where undefined): lists of 4 in
        the order of :data:`JOINT_NAMES`; ``cutoff_hz``; and, when both poses are
        given, ``cartesian_rmse`` (:func:`cartesian_rmse`).
    """
    errors = tracking_errors(q_m, q_ref_m)
    u = _joints(u_v, "run_metrics: u_v")
    q = _joints(q_m, "run_metrics: q_m")
    _same_n(t_s, (q, "q_m"), (u, "u_v"))
    high = command_high_frequency(t_s, u, cutoff_hz=cutoff_hz)
    metrics = {
        "rmse_m": errors["rms_error_m"],
        "max_error_m": errors["max_abs_error_m"],
        "iae_m_s": integral_absolute_error(t_s, q_ref_m, q).tolist(),
        "tve": total_variation_of_effort(t_s, u).tolist(),
        "tvc": total_variation(u).tolist(),
        "lag_s": lags_s(t_s, q_ref_m, q, max_lag_s=max_lag_s),
        "hf_share": _listed(high["share"]),
        "hf_rms": _listed(high["rms"]),
        "cutoff_hz": float(cutoff_hz),
    }
    if (pose_reference is None) != (pose_measured is None):
        raise ValueError("run_metrics: give both pose_reference and pose_measured, or neither")
    if pose_reference is not None:
        metrics["cartesian_rmse"] = cartesian_rmse(pose_reference, pose_measured)
    return metrics
