"""Analysis of recorded runs: joint tracking errors, phase offsets, Cartesian errors.

Pure functions (numpy/scipy, no I/O, no state) that reduce a recorded run to
the numbers the paper reports (MECHANISM.md, "The paper's experiments"):

- Table 3: the mean error of the four actuated joints ``(q13, q23, q33, q42)``, m;
- the phase offset between measured and reference joint trajectories,
  41.5 ± 7.0 ms in the paper, defined by shift registration after Ramsay &
  Silverman: the time shift ``δ`` minimising ``∫ (x(t + δ) − x_ref(t))² dt``,
  started from the cross-correlation peak and refined to sub-sample precision.

Sign conventions:

- an error is **measured − reference** (a joint longer than its reference has a
  positive error; a pose above its reference in ``z`` a positive ``z`` error);
- a phase offset ``δ`` is **positive when the measured signal lags** the
  reference: ``x(t) ≈ x_ref(t − δ)``, so ``x(t + δ) ≈ x_ref(t)``.

Arrays of joints are ``(n, 4)`` in the order of :data:`JOINT_NAMES`, metres;
poses are ``(n, 4)`` ``(x, z, pitch, yaw)`` in m and rad (``docs/conventions.md``);
times are ``(n,)`` in seconds with uniform spacing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from rehabpm.geometry import Geometry

if TYPE_CHECKING:
    from scipy.interpolate import CubicSpline
from rehabpm.kinematics import JOINT_NAMES, POSE_NAMES, POSE_UNITS, Status, forward

__all__ = [
    "PAPER_PHASE_OFFSET_S",
    "PAPER_TABLE3",
    "STD_DDOF",
    "cartesian_errors",
    "checked_samples",
    "phase_offset",
    "phase_offsets",
    "phase_offsets_per_cycle",
    "table3",
    "tracking_errors",
    "uniform_time_step",
]


PAPER_TABLE3: dict[str, list[float]] = {
    "movement_1": [-4.570e-5, -2.0528e-5, -2.8629e-5, 4.3646e-5],
    "movement_2": [-8.961e-5, -4.6443e-5, -1.082e-4, 3.343e-4],
}
"""The paper's Table 3: mean error (m) of q13, q23, q33, q42 per movement (MECHANISM.md)."""
PAPER_PHASE_OFFSET_S = (0.0415, 0.0070)
"""The paper's phase offset, mean and spread, s (MECHANISM.md): 41.5 ± 7.0 ms."""

STD_DDOF = 1
"""Every ``std`` returned here is the *sample* standard deviation (``ddof = 1``)."""
UNIFORM_RTOL = 1e-6
"""Largest relative deviation of a time step from the mean step for "uniform" sampling."""
_MIN_SAMPLES = 4
"""Fewest samples a phase offset is computed from (a cubic spline needs four)."""
_MIN_OVERLAP = 3
"""Shortest overlap (in sample steps) the registration cost may be evaluated on."""
_XATOL_SAMPLES = 1e-7
"""Tolerance of the sub-sample refinement, in samples (0.1 ns at 1 kHz)."""
_MAX_RECENTRES = 4
"""Times the ±1-sample refinement interval may move when its minimum lands on a bound."""


# --------------------------------------------------------------------------- #
# Input checks
# --------------------------------------------------------------------------- #


def _finite(array: np.ndarray, what: str, columns: Sequence[str] | None = None) -> None:
    """Raise ValueError naming the first non-finite row (and column) of ``array``."""
    bad = ~np.isfinite(array)
    if not np.any(bad):
        return
    first = np.argwhere(bad)[0]
    where = f"row {int(first[0])}"
    if array.ndim == 2:
        column = int(first[1])
        name = columns[column] if columns is not None else str(column)
        where += f", column {column} ({name})"
    raise ValueError(f"{what}: {int(bad.sum())} NaN or infinite value(s), the first at {where}")


def _samples(values: object, what: str, columns: Sequence[str]) -> np.ndarray:
    """``values`` as a finite float ``(n, len(columns))`` array, ``n >= 1``."""
    array = np.asarray(values, dtype=float)
    width = len(columns)
    if array.ndim != 2 or array.shape[1] != width:
        raise ValueError(
            f"{what}: expected shape (n, {width}) with columns {tuple(columns)}, got {array.shape}"
        )
    if array.shape[0] < 1:
        raise ValueError(f"{what}: needs at least 1 sample, got 0")
    _finite(array, what, columns)
    return array


def _same_shape(a: np.ndarray, b: np.ndarray, what_a: str, what_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: {what_a} has shape {a.shape}, {what_b} {b.shape}")


def _time_step(t_s: object, n: int | None = None) -> float:
    """Check that ``t_s`` is ``(n,)``, finite, increasing and uniform; return its step, s."""
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t_s: expected a 1-D array of times (s), got shape {t.shape}")
    if n is not None and t.shape[0] != n:
        raise ValueError(f"shape mismatch: t_s has {t.shape[0]} samples, the signals {n}")
    if t.shape[0] < _MIN_SAMPLES:
        raise ValueError(f"t_s: needs at least {_MIN_SAMPLES} samples, got {t.shape[0]}")
    _finite(t, "t_s")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        first = int(np.flatnonzero(steps <= 0.0)[0])
        raise ValueError(
            f"t_s: times must increase strictly; t_s[{first + 1}] = {t[first + 1]!r} "
            f"follows t_s[{first}] = {t[first]!r}"
        )
    step = (t[-1] - t[0]) / (t.shape[0] - 1)
    deviation = np.abs(steps - step)
    worst = int(np.argmax(deviation))
    if deviation[worst] > UNIFORM_RTOL * step:
        raise ValueError(
            f"t_s: sampling is not uniform: step {worst} is {steps[worst]!r} s, the mean "
            f"step {step!r} s (relative tolerance {UNIFORM_RTOL}); resample the record first"
        )
    return float(step)


def _signal(values: object, what: str, n: int | None = None) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{what}: expected a 1-D signal, got shape {x.shape}")
    if n is not None and x.shape[0] != n:
        raise ValueError(f"shape mismatch: {what} has {x.shape[0]} samples, t_s {n}")
    _finite(x, what)
    return x


def checked_samples(values: object, what: str, columns: Sequence[str]) -> np.ndarray:
    """``values`` as a finite float ``(n, len(columns))`` array with ``n >= 1``.

    The check every function here applies to its ``(n, 4)`` inputs, public for the
    other analyses (``rehabpm.study``). Raises ValueError naming ``what``, the
    expected columns, and the first NaN/infinite row and column.
    """
    return _samples(values, what, columns)


def uniform_time_step(t_s: object, n: int | None = None) -> float:
    """The step (s) of ``(n,)`` sample times that are finite, strictly increasing
    and uniform (relative tolerance :data:`UNIFORM_RTOL`), at least 4 of them.

    Raises ValueError saying which of these fails and where (``n``: the number of
    samples the times must match).
    """
    return _time_step(t_s, n)


# --------------------------------------------------------------------------- #
# Tracking errors (Table 3)
# --------------------------------------------------------------------------- #


def tracking_errors(measured: object, reference: object) -> dict:
    """Per-joint statistics of the tracking error ``e = measured − reference``.

    Args:
        measured: ``(n, 4)`` measured ``(q13, q23, q33, q42)``, m.
        reference: ``(n, 4)`` reference joints, m, sample by sample.

    Returns:
        A dict with ``joints`` (the four names), ``mean_error_m``, ``rms_error_m``
        and ``max_abs_error_m`` (lists of 4 floats, m; the mean is signed:
        positive where the joint is on average longer than its reference, the
        quantity of the paper's Table 3) and ``samples`` (``n``).

    Raises:
        ValueError: a shape other than ``(n, 4)``, the two shapes differ, ``n < 1``,
            or a NaN/infinite value (the message names its row and joint).
    """
    q = _samples(measured, "tracking_errors: measured", JOINT_NAMES)
    q_ref = _samples(reference, "tracking_errors: reference", JOINT_NAMES)
    _same_shape(q, q_ref, "measured", "reference")
    error = q - q_ref
    return {
        "joints": list(JOINT_NAMES),
        "mean_error_m": np.mean(error, axis=0).tolist(),
        "rms_error_m": np.sqrt(np.mean(error * error, axis=0)).tolist(),
        "max_abs_error_m": np.max(np.abs(error), axis=0).tolist(),
        "samples": int(error.shape[0]),
    }


# --------------------------------------------------------------------------- #
# Phase offset (shift registration)
# --------------------------------------------------------------------------- #


_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(4)
"""4-point Gauss-Legendre rule on [-1, 1]: exact for the degree-6 square of a cubic piece."""


def _overlap(n: int, lo: float, hi: float) -> tuple[float, float]:
    """Reference-time interval ``[a, b]`` (samples) where ``u + s`` stays inside
    ``[0, n − 1]`` for every shift ``s`` in ``[lo, hi]`` (samples)."""
    return max(0.0, -lo), min(float(n - 1), n - 1 - hi)


def _shift_cost(
    s: float, spline: CubicSpline, spline_ref: CubicSpline, a: float, b: float
) -> float:
    """``(1 / (b − a)) ∫_a^b (x̂(u + s) − x̂_ref(u))² du`` in sample units, exactly.

    ``x̂`` and ``x̂_ref`` are the cubic-spline interpolants (knots at the integers);
    their difference is a cubic between consecutive points of the union of the
    knots ``k`` and ``k − s``, so 4 Gauss-Legendre nodes per piece integrate its
    square exactly.
    """
    inner = np.arange(math.floor(a) + 1, math.ceil(b), dtype=float)
    shifted = np.arange(math.floor(a + s) + 1, math.ceil(b + s), dtype=float) - s
    edges = np.unique(np.concatenate(([a, b], inner, shifted[(shifted > a) & (shifted < b)])))
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    u = (mid[:, None] + half[:, None] * _GAUSS_NODES).ravel()
    d = spline(u + s) - spline_ref(u)
    weights = (half[:, None] * _GAUSS_WEIGHTS).ravel()
    return float(np.dot(weights, d * d)) / (b - a)


def _register(x: np.ndarray, x_ref: np.ndarray, max_lag: float) -> float:
    """Shift registration in sample units: the ``s`` (``|s| <= max_lag``) minimising
    :func:`_shift_cost`. See :func:`phase_offset`."""
    # scipy is imported here, not with the module: a run's summary needs only
    # tracking_errors, and scipy takes about a second to import.
    from scipy.interpolate import CubicSpline
    from scipy.optimize import minimize_scalar
    from scipy.signal import correlate, correlation_lags

    n = x.shape[0]
    xc = x - np.mean(x)
    rc = x_ref - np.mean(x_ref)
    if np.ptp(x) == 0.0 or np.ptp(x_ref) == 0.0:
        raise ValueError("phase_offset: a signal is constant; its phase offset is undefined")
    # correlate(x, x_ref)[lag] = sum_k x[k + lag] x_ref[k]: its peak is at +d when x lags by d.
    corr = correlate(xc, rc, mode="full")
    lags = correlation_lags(n, n, mode="full")
    window = np.abs(lags) <= max_lag
    start = int(lags[window][np.argmax(corr[window])])

    knots = np.arange(n, dtype=float)
    spline = CubicSpline(knots, x)
    spline_ref = CubicSpline(knots, x_ref)

    def bracket(centre: float) -> tuple[float, float, float, float]:
        lo, hi = max(centre - 1.0, -max_lag), min(centre + 1.0, max_lag)
        a, b = _overlap(n, lo, hi)
        if b - a < _MIN_OVERLAP:
            raise ValueError(
                f"phase_offset: a shift of {max(abs(lo), abs(hi)):.1f} samples leaves less "
                f"than {_MIN_OVERLAP} samples of overlap; reduce max_lag_s"
            )
        return lo, hi, a, b

    # Descend on whole samples to the cost's local minimum nearest the peak: on short or
    # non-periodic records the correlation's triangular taper pulls its peak towards 0.
    best = float(start)
    for _ in range(2 * math.ceil(max_lag) + 2):
        lo, hi, a, b = bracket(best)
        candidates = [c for c in (best - 1.0, best, best + 1.0) if lo <= c <= hi]
        costs = [_shift_cost(c, spline, spline_ref, a, b) for c in candidates]
        step = candidates[int(np.argmin(costs))]
        if step == best:
            break
        best = step

    # Sub-sample refinement within ±1 sample (moved if its minimum lands on an inner bound).
    for _ in range(_MAX_RECENTRES + 1):
        lo, hi, a, b = bracket(best)
        result = minimize_scalar(
            _shift_cost,
            bounds=(lo, hi),
            args=(spline, spline_ref, a, b),
            method="bounded",
            options={"xatol": _XATOL_SAMPLES},
        )
        best = float(result.x)
        on_lo = best - lo < 1e-3 and lo > -max_lag
        on_hi = hi - best < 1e-3 and hi < max_lag
        if not (on_lo or on_hi):
            break
    return best


def phase_offset(
    t_s: object, measured: object, reference: object, *, max_lag_s: float = 0.5
) -> float:
    """Time shift ``δ`` (s) registering ``measured`` onto ``reference``.

    ``δ`` minimises the shift-registration cost (Ramsay & Silverman)

        C(δ) = (1 / |O|) ∫_O (x(t + δ) − x_ref(t))² dt,

    and is positive when the measured signal lags the reference
    (``x(t) ≈ x_ref(t − δ)``). ``O`` is the overlap: the reference times at which
    ``x(t + δ)`` exists for *every* ``δ`` of the current search interval (±1
    sample), so it is fixed while the minimiser runs and ``C`` has no jumps where
    a sample would enter or leave it. The cost is normalised by the overlap
    length ``|O|`` so that shifts, which shorten the overlap, change it fairly
    (a plain integral would favour the shift with the shortest overlap). ``C``
    is the raw signals' cost, as defined (not mean-removed): a constant
    difference ``b`` between them adds ``b²`` plus ``2b`` times the mean of the
    shifted difference, which is near zero over whole periods.

    Algorithm: (1) the integer lag of the peak of the cross-correlation of the
    mean-removed signals within ``±max_lag_s`` (``scipy.signal.correlate`` and
    ``correlation_lags``); (2) a descent over whole-sample shifts from there to
    the nearest local minimum of ``C`` (on short or non-periodic records the
    correlation's triangular taper pulls its peak towards zero lag; on long
    periodic ones this takes no step); (3) bounded Brent minimisation of ``C``
    (``scipy.optimize.minimize_scalar``) over ±1 sample around it, clipped to
    ``±max_lag_s`` and re-centred if the minimum lands on an inner bound.

    Interpolation: both signals are replaced by their **cubic splines** (knots at
    the samples) and the integral is evaluated exactly in continuous time
    (Gauss-Legendre on the union of both knot sets), not as a sum over the
    reference samples. Cubic rather than linear: on smooth signals the spline is
    exact to O(h⁴) (linear: O(h²)) and ``C`` becomes twice differentiable, with
    no kinks at whole-sample shifts for the minimiser. Continuous rather than
    on the sample grid: an interpolant evaluated at a fractional offset is a
    fractional-delay filter whose gain depends on the fraction (linear
    interpolation halves white noise's variance at half a sample, the cubic
    spline less), so a sum over samples is biased towards half-sample shifts by
    the measurement noise; for the 41.5 ms tests (0.25-0.5 Hz, noise 2e-5 m)
    that bias was 0.07-0.19 ms with the cubic spline, while the continuous
    integral's noise term does not depend on the fraction at all.

    Args:
        t_s: ``(n,)`` sample times, s; uniform spacing (relative tolerance
            :data:`UNIFORM_RTOL`), ``n >= 4``.
        measured: ``(n,)`` measured signal ``x`` (any unit, e.g. m).
        reference: ``(n,)`` reference signal ``x_ref``, same unit, same times.
        max_lag_s: largest ``|δ|`` searched, s (> 0).

    Returns:
        ``δ`` in seconds, to sub-sample precision (the refinement stops at
        1e-7 samples).

    Raises:
        ValueError: shapes differ or are not 1-D, non-uniform or non-increasing
            times, NaN/infinite values (the message names the signal and index),
            a constant signal, ``max_lag_s <= 0``, or a lag leaving too little overlap.
    """
    step = _time_step(t_s)
    n = int(np.asarray(t_s).shape[0])
    x = _signal(measured, "phase_offset: measured", n)
    x_ref = _signal(reference, "phase_offset: reference", n)
    return _offset(step, x, x_ref, max_lag_s)


def _offset(step: float, x: np.ndarray, x_ref: np.ndarray, max_lag_s: float) -> float:
    if not (math.isfinite(max_lag_s) and max_lag_s > 0.0):
        raise ValueError(f"phase_offset: max_lag_s must be a positive time (s), got {max_lag_s}")
    n = x.shape[0]
    max_lag = min(max_lag_s / step, float(n - _MIN_OVERLAP))
    return _register(x, x_ref, max_lag) * step


def _joint_signals(
    t_s: object, measured: object, reference: object, what: str
) -> tuple[float, np.ndarray, np.ndarray]:
    q = _samples(measured, f"{what}: measured", JOINT_NAMES)
    q_ref = _samples(reference, f"{what}: reference", JOINT_NAMES)
    _same_shape(q, q_ref, "measured", "reference")
    step = _time_step(t_s, q.shape[0])
    return step, q, q_ref


def phase_offsets(
    t_s: object, measured: object, reference: object, *, max_lag_s: float = 0.5
) -> dict:
    """:func:`phase_offset` of each joint of ``(n, 4)`` records.

    Args:
        t_s: ``(n,)`` uniform sample times, s.
        measured, reference: ``(n, 4)`` joints ``(q13, q23, q33, q42)``, m.
        max_lag_s: largest ``|δ|`` searched, s.

    Returns:
        A dict with ``joints`` (names), ``per_joint`` (4 offsets, s; positive:
        the measured joint lags its reference), ``mean`` and ``std`` (s) of
        the four; ``std`` is the sample standard deviation (``ddof = 1``,
        :data:`STD_DDOF`).

    Raises:
        ValueError: as :func:`phase_offset`, and shapes other than ``(n, 4)``.
    """
    step, q, q_ref = _joint_signals(t_s, measured, reference, "phase_offsets")
    per_joint = [_offset(step, q[:, j], q_ref[:, j], max_lag_s) for j in range(4)]
    return {
        "joints": list(JOINT_NAMES),
        "per_joint": per_joint,
        "mean": float(np.mean(per_joint)),
        "std": float(np.std(per_joint, ddof=STD_DDOF)),
    }


def phase_offsets_per_cycle(
    t_s: object,
    measured: object,
    reference: object,
    *,
    period_s: float,
    max_lag_s: float | None = None,
) -> dict:
    """Phase offset of each joint in each whole cycle of a periodic movement.

    The record is cut into consecutive cycles of ``period_s`` from its first
    sample (cycle ``c`` holds the samples ``round(c P / h) <= k < round((c + 1) P / h)``,
    ``h`` the time step); the samples after the last whole cycle are dropped.
    Each cycle is registered on its own, as :func:`phase_offset` does (the shift
    only uses samples inside the cycle).

    Args:
        t_s: ``(n,)`` uniform sample times, s.
        measured, reference: ``(n, 4)`` joints ``(q13, q23, q33, q42)``, m.
        period_s: the movement's period ``P``, s; at least 4 samples.
        max_lag_s: largest ``|δ|`` searched, s. ``None``: a quarter period, at
            most 0.5 s (a periodic signal's shift is only defined modulo ``P``).

    Returns:
        A dict with ``per_cycle`` (``cycles`` lists of 4 offsets, s),
        ``per_joint_mean`` (4, s, mean over the cycles), ``mean`` and ``std``
        (s) over all cycle × joint values (``std``: sample, ``ddof = 1``) and
        ``cycles`` (int).

    Raises:
        ValueError: as :func:`phase_offsets`; a non-positive period, one shorter
            than 4 samples, or a record shorter than one period.
    """
    step, q, q_ref = _joint_signals(t_s, measured, reference, "phase_offsets_per_cycle")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"phase_offsets_per_cycle: period_s must be positive (s), got {period_s}")
    per = period_s / step
    if per < _MIN_SAMPLES:
        raise ValueError(
            f"phase_offsets_per_cycle: period_s = {period_s} s is {per:.2f} samples; "
            f"at least {_MIN_SAMPLES} are needed"
        )
    n = q.shape[0]
    # n samples cover n * h seconds (each sample stands for one step).
    cycles = math.floor(n / per + 1e-9)
    if cycles < 1:
        raise ValueError(
            f"phase_offsets_per_cycle: the record ({n} samples, {n * step:.6g} s) is shorter "
            f"than one period ({period_s} s)"
        )
    lag = min(0.5, period_s / 4.0) if max_lag_s is None else max_lag_s
    per_cycle = []
    for c in range(cycles):
        lo, hi = round(c * per), min(n, round((c + 1) * per))
        per_cycle.append([_offset(step, q[lo:hi, j], q_ref[lo:hi, j], lag) for j in range(4)])
    values = np.array(per_cycle)
    return {
        "per_cycle": per_cycle,
        "per_joint_mean": np.mean(values, axis=0).tolist(),
        "mean": float(np.mean(values)),
        "std": float(np.std(values, ddof=STD_DDOF)),
        "cycles": cycles,
    }


# --------------------------------------------------------------------------- #
# Cartesian errors
# --------------------------------------------------------------------------- #


def cartesian_errors(
    geometry: Geometry, q_measured: object, pose_reference: object, *, guess: object = None
) -> dict:
    """Pose errors of a run: forward kinematics of the measured joints − reference poses.

    The measured joints are mapped to poses by :func:`rehabpm.kinematics.forward`
    (batch path, Newton from ``guess``; default: the reference poses, which keeps
    each solve in the reference's assembly mode).

    Args:
        geometry: the robot.
        q_measured: ``(n, 4)`` measured ``(q13, q23, q33, q42)``, m. A NaN row is
            not an error: forward kinematics reports it (``NOT_FINITE``) and it is
            excluded like any non-converged sample.
        pose_reference: ``(n, 4)`` reference poses ``(x, z, pitch, yaw)``, m and rad;
            must be finite.
        guess: ``(4,)`` or ``(n, 4)`` starting poses for Newton; ``None``: ``pose_reference``.

    Returns:
        A dict with ``pose_measured`` (``(n, 4)`` array, m and rad; NaN in the rows
        that did not converge), ``names`` ``("x", "z", "pitch", "yaw")``, ``units``
        ``("m", "m", "rad", "rad")``, ``mean_error``, ``rms_error`` and
        ``max_abs_error`` (lists of 4, in ``units``; error = measured − reference)
        over the converged samples only, ``converged`` (``(n,)`` bool), ``status``
        (``(n,)`` :class:`~rehabpm.kinematics.Status` codes: why a row failed),
        ``converged_fraction``, ``non_converged`` (count) and ``samples`` (``n``).

    Raises:
        ValueError: shapes other than ``(n, 4)`` or differing, a NaN/infinite
            reference pose, or no sample converged.
    """
    q = np.asarray(q_measured, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] < 1:
        raise ValueError(
            f"cartesian_errors: q_measured: expected shape (n, 4) with n >= 1 and columns "
            f"{JOINT_NAMES}, got {q.shape}"
        )
    pose_ref = _samples(pose_reference, "cartesian_errors: pose_reference", POSE_NAMES)
    _same_shape(q, pose_ref, "q_measured", "pose_reference")
    start = pose_ref if guess is None else np.asarray(guess, dtype=float)
    result = forward(geometry, q, start)
    converged = np.asarray(result.converged, dtype=bool).reshape(-1)
    status = np.asarray(result.status, dtype=np.int8).reshape(-1)
    pose = np.where(converged[:, None], np.asarray(result.pose, dtype=float), np.nan)
    count = int(np.count_nonzero(converged))
    if count == 0:
        first = Status(int(status[0])).name
        raise ValueError(
            f"cartesian_errors: forward kinematics converged for none of the {q.shape[0]} "
            f"samples (the first: {first})"
        )
    error = pose[converged] - pose_ref[converged]
    return {
        "pose_measured": pose,
        "names": POSE_NAMES,
        "units": POSE_UNITS,
        "mean_error": np.mean(error, axis=0).tolist(),
        "rms_error": np.sqrt(np.mean(error * error, axis=0)).tolist(),
        "max_abs_error": np.max(np.abs(error), axis=0).tolist(),
        "converged": converged,
        "status": status,
        "converged_fraction": count / q.shape[0],
        "non_converged": int(q.shape[0] - count),
        "samples": int(q.shape[0]),
    }


# --------------------------------------------------------------------------- #
# Table 3 side by side
# --------------------------------------------------------------------------- #


def table3(mean_error_m: Mapping[str, object]) -> list[dict]:
    """Our mean joint errors next to the paper's Table 3.

    Args:
        mean_error_m: per movement (``"movement_1"``, ``"movement_2"``, any subset
            of :data:`PAPER_TABLE3`), 4 mean errors ``(q13, q23, q33, q42)`` in m,
            measured − reference, or a :func:`tracking_errors` result.

    Returns:
        One row per movement and joint, in that order: a dict with ``movement``,
        ``joint``, ``paper_m``, ``measured_m`` and ``difference_m``
        (``measured_m − paper_m``), all in m.

    Raises:
        ValueError: an unknown movement, or not 4 finite values.
    """
    rows = []
    for movement, values in mean_error_m.items():
        if movement not in PAPER_TABLE3:
            raise ValueError(
                f"table3: unknown movement {movement!r}; expected one of {sorted(PAPER_TABLE3)}"
            )
        if isinstance(values, Mapping):
            values = values["mean_error_m"]
        ours = np.asarray(values, dtype=float)
        if ours.shape != (4,):
            raise ValueError(
                f"table3: {movement}: expected 4 mean errors {JOINT_NAMES}, got shape {ours.shape}"
            )
        _finite(ours, f"table3: {movement}")
        for name, paper, value in zip(JOINT_NAMES, PAPER_TABLE3[movement], ours, strict=True):
            rows.append(
                {
                    "movement": movement,
                    "joint": name,
                    "paper_m": paper,
                    "measured_m": float(value),
                    "difference_m": float(value) - paper,
                }
            )
    return rows
