"""The controller study's statistics, as the lab's protocol does them (docs/study.md).

Scaglia et al. 2025 (CC BY 4.0): one scalar per run and joint (no
pseudo-replication), N paired runs per controller (run ``k`` of every
controller shares a seed). Per joint:

- Friedman's test over the ``k`` controllers (``scipy.stats.friedmanchisquare``);
- post hoc, per pair and joint, the exact Wilcoxon signed-rank test
  (``scipy.stats.wilcoxon(method="exact")``), significant below
  ``alpha / (pairs × joints)`` (Bonferroni);
- the effect size ``r = |z| / sqrt(N)``, ``z`` the signed-rank statistic's normal
  approximation (the lab's 0.88 for ``W = 78``, ``N = 12``; see :func:`wilcoxon_pair`);
- the bootstrap 95 % confidence interval of the mean paired difference
  (``scipy.stats.bootstrap``, BCa, 5000 resamples, seeded);
- the post-hoc power of the test (``scipy.stats.power``, Monte Carlo).

Every result is a plain dict of floats, ints, strings and lists (JSON-able).
A paired difference is always ``a − b`` for the pair ``(a, b)``: positive
when ``a``'s metric is larger (for an error: ``b`` is better).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from itertools import combinations

import numpy as np

from rehabpm.kinematics import JOINT_NAMES

__all__ = [
    "BOOTSTRAP_RESAMPLES",
    "POWER_RESAMPLES",
    "compare_controllers",
    "friedman",
    "paired_values",
    "wilcoxon_pair",
]

BOOTSTRAP_RESAMPLES = 5000
"""The protocol's bootstrap resamples."""
POWER_RESAMPLES = 2000
"""Monte Carlo samples of the power estimate (its standard error is at most 0.011)."""
CONFIDENCE = 0.95


def _column(values: object, what: str) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.shape[0] < 2:
        raise ValueError(f"{what}: expected a 1-D array of at least 2 runs, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what}: NaN or infinite value at run {int(np.argmin(np.isfinite(x)))}")
    return x


def friedman(samples: Sequence[object]) -> dict:
    """Friedman's test over ``k >= 3`` paired samples (``(N,)`` each, run ``i`` paired).

    Returns:
        ``{"statistic", "p_value", "k", "n"}`` (chi-square statistic with ties
        corrected, scipy's asymptotic p-value, ``k - 1`` degrees of freedom).
    """
    from scipy.stats import friedmanchisquare

    columns = [_column(s, f"friedman: sample {i}") for i, s in enumerate(samples)]
    if len(columns) < 3:
        raise ValueError(f"friedman: needs at least 3 controllers, got {len(columns)}")
    if len({c.shape[0] for c in columns}) != 1:
        raise ValueError(f"friedman: samples differ in length: {[c.shape[0] for c in columns]}")
    result = friedmanchisquare(*columns)
    return {
        "statistic": float(result.statistic),
        "p_value": float(result.pvalue),
        "k": len(columns),
        "n": int(columns[0].shape[0]),
    }


def _signed_ranks(d: np.ndarray) -> tuple[float, float, int, float]:
    """``(W+, W-, n, sigma)``: rank sums of the non-zero differences and the null
    standard deviation of ``W+`` with the tie correction."""
    from scipy.stats import rankdata

    nonzero = d[d != 0.0]
    n = nonzero.shape[0]
    ranks = rankdata(np.abs(nonzero))
    w_plus = float(np.sum(ranks[nonzero > 0.0]))
    w_minus = float(np.sum(ranks[nonzero < 0.0]))
    _, counts = np.unique(np.abs(nonzero), return_counts=True)
    variance = n * (n + 1) * (2 * n + 1) / 24.0 - np.sum(counts**3 - counts) / 48.0
    return w_plus, w_minus, n, math.sqrt(variance)


def wilcoxon_pair(
    a: object,
    b: object,
    *,
    alpha: float = 0.05,
    seed: int = 0,
    bootstrap_resamples: int = BOOTSTRAP_RESAMPLES,
    power_resamples: int = POWER_RESAMPLES,
) -> dict:
    """Exact Wilcoxon signed-rank test of the paired ``d = a − b`` (``(N,)`` each).

    Zero differences are dropped (scipy's ``zero_method="wilcox"``); ``n`` is what
    is left.

    Effect size: ``r = |z| / sqrt(n)`` with ``z = (W+ − n(n+1)/4) / sigma``, the
    normal approximation of ``W+`` (tie-corrected ``sigma``, no continuity
    correction; scipy's ``method="approx"`` statistic). This is how the lab's
    ``r = 0.88`` for ``W = 78``, ``N = 12`` comes out (``z = 39 / sqrt(162.5) =
    3.06``). The ``z`` of the exact p-value's normal quantile,
    ``z_p = Φ⁻¹(1 − p / 2)``, is reported as ``z_from_p`` and ``r_from_p``; it gives
    ``3.49`` and ``1.01`` there (at ``n = 12`` the exact tail is lighter than the
    normal one), so it is not the lab's ``r``.

    Post-hoc power: the probability that the exact test rejects at ``alpha``
    when ``n`` differences are drawn from a normal distribution with the
    observed mean and standard deviation (``scipy.stats.power``, Monte Carlo with
    ``power_resamples`` draws, seeded). Observed power is a function of the
    p-value and adds no evidence of its own; the protocol reports it.

    Returns:
        ``w_plus``, ``w_minus`` (rank sums, ``W+`` the positive differences'),
        ``statistic`` (scipy's: ``min(W+, W-)``), ``p_value`` (exact, two-sided),
        ``n``, ``z``, ``r``, ``z_from_p``, ``r_from_p``, ``mean_difference``,
        ``ci95`` (``[low, high]``, BCa bootstrap of the mean difference; the
        degenerate case of identical differences gives ``[d, d]``), ``power``. When
        every difference is zero: ``n = 0``, ``p_value = 1``, ``r = 0`` and a ``note``.
    """
    from scipy.stats import bootstrap, norm, power, wilcoxon

    x = _column(a, "wilcoxon_pair: a")
    y = _column(b, "wilcoxon_pair: b")
    if x.shape != y.shape:
        raise ValueError(f"wilcoxon_pair: a has {x.shape[0]} runs, b {y.shape[0]}")
    d = x - y
    w_plus, w_minus, n, sigma = _signed_ranks(d)
    if n == 0:
        # Identical runs (e.g. two controllers holding the same rest pose): no evidence of
        # a difference, which is p = 1, not an error that would sink the whole comparison.
        return {
            "w_plus": 0.0, "w_minus": 0.0, "statistic": 0.0, "p_value": 1.0, "n": 0,
            "z": 0.0, "r": 0.0, "z_from_p": 0.0, "r_from_p": 0.0, "mean_difference": 0.0,
            "ci95": [0.0, 0.0], "power": 0.0,
            "note": "every paired difference is zero: nothing to test (p = 1)",
        }  # fmt: skip
    result = wilcoxon(d, method="exact")
    p = float(result.pvalue)
    z = (w_plus - n * (n + 1) / 4.0) / sigma if sigma > 0.0 else 0.0
    z_from_p = float(norm.isf(p / 2.0))
    rng = np.random.default_rng(seed)
    mean = float(np.mean(d))
    if np.ptp(d) == 0.0:
        ci = [mean, mean]
    else:
        boot = bootstrap(
            (d,), np.mean, n_resamples=bootstrap_resamples, confidence_level=CONFIDENCE, rng=rng
        )
        ci = [float(boot.confidence_interval.low), float(boot.confidence_interval.high)]
    spread = float(np.std(d, ddof=1))

    def test(sample: np.ndarray, axis: int = -1) -> np.ndarray:
        return wilcoxon(sample, axis=axis, method="exact").pvalue

    def draws(size: tuple[int, ...]) -> np.ndarray:
        return rng.normal(mean, spread, size=size)

    estimate = power(test, draws, (n,), significance=alpha, n_resamples=power_resamples)
    return {
        "w_plus": w_plus,
        "w_minus": w_minus,
        "statistic": float(result.statistic),
        "p_value": p,
        "n": n,
        "z": float(z),
        "r": abs(float(z)) / math.sqrt(n),
        "z_from_p": z_from_p,
        "r_from_p": z_from_p / math.sqrt(n),
        "mean_difference": mean,
        "ci95": ci,
        "power": float(np.asarray(estimate.power).reshape(-1)[0]),
    }


def compare_controllers(
    values: Mapping[str, object],
    *,
    metric: str = "rmse_m",
    alpha: float = 0.05,
    seed: int = 0,
    bootstrap_resamples: int = BOOTSTRAP_RESAMPLES,
    power_resamples: int = POWER_RESAMPLES,
) -> dict:
    """The protocol's tests on one metric: ``values[controller]`` is ``(N, 4)``,
    row ``i`` run ``i`` (paired across controllers), columns the joints.

    Returns:
        ``metric``, ``controllers``, ``joints``, ``n_runs``, ``alpha``,
        ``comparisons`` (pairs × joints) and ``alpha_corrected`` (Bonferroni);
        ``friedman``: one dict per joint (:func:`friedman` plus ``joint``;
        ``None`` with fewer than 3 controllers); ``wilcoxon``: one dict per pair
        and joint (:func:`wilcoxon_pair` plus ``a``, ``b``, ``joint``,
        ``p_bonferroni`` = ``min(1, p × comparisons)`` and ``significant``:
        ``p < alpha_corrected``), pairs in the order of ``values``, ``d = a − b``.
        The power is computed at ``alpha_corrected``.
    """
    names = list(values)
    if len(names) < 2:
        raise ValueError(f"compare_controllers: needs at least 2 controllers, got {names}")
    arrays = {}
    for name in names:
        array = np.asarray(values[name], dtype=float)
        if array.ndim != 2 or array.shape[1] != len(JOINT_NAMES):
            raise ValueError(
                f"compare_controllers: {name}: expected shape (runs, 4), got {array.shape}"
            )
        arrays[name] = array
    runs = {array.shape[0] for array in arrays.values()}
    if len(runs) != 1:
        raise ValueError(
            "compare_controllers: controllers differ in their number of runs: "
            + ", ".join(f"{k} {v.shape[0]}" for k, v in arrays.items())
        )
    pairs = list(combinations(names, 2))
    comparisons = len(pairs) * len(JOINT_NAMES)
    corrected = alpha / comparisons
    friedman_rows = None
    if len(names) >= 3:
        friedman_rows = [
            {"joint": joint, **friedman([arrays[name][:, j] for name in names])}
            for j, joint in enumerate(JOINT_NAMES)
        ]
    wilcoxon_rows = []
    for p_index, (a, b) in enumerate(pairs):
        for j, joint in enumerate(JOINT_NAMES):
            row = wilcoxon_pair(
                arrays[a][:, j],
                arrays[b][:, j],
                alpha=corrected,
                seed=seed + 1000 * p_index + j,
                bootstrap_resamples=bootstrap_resamples,
                power_resamples=power_resamples,
            )
            row["p_bonferroni"] = min(1.0, row["p_value"] * comparisons)
            row["significant"] = row["p_value"] < corrected
            wilcoxon_rows.append({"a": a, "b": b, "joint": joint, **row})
    return {
        "metric": metric,
        "controllers": names,
        "joints": list(JOINT_NAMES),
        "n_runs": runs.pop(),
        "alpha": alpha,
        "comparisons": comparisons,
        "alpha_corrected": corrected,
        "friedman": friedman_rows,
        "wilcoxon": wilcoxon_rows,
    }


def paired_values(runs: Sequence[Mapping], metric: str) -> dict[str, np.ndarray]:
    """``study.json``'s ``runs`` (``controller``, ``run``, ``metrics``) as
    :func:`compare_controllers` takes them: per controller, ``(N, 4)`` sorted by
    the pair index ``run``. Every controller must have the same run indices, once.
    """
    by_controller: dict[str, dict[int, list[float]]] = {}
    for entry in runs:
        rows = by_controller.setdefault(str(entry["controller"]), {})
        index = int(entry["run"])
        if index in rows:
            raise ValueError(f"paired_values: {entry['controller']} has run {index} twice")
        rows[index] = list(entry["metrics"][metric])
    indices = {name: sorted(rows) for name, rows in by_controller.items()}
    if len({tuple(v) for v in indices.values()}) > 1:
        raise ValueError(f"paired_values: the controllers' runs are not paired: {indices}")
    return {
        name: np.array([rows[i] for i in sorted(rows)], dtype=float)
        for name, rows in by_controller.items()
    }
