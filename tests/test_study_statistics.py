"""The study's statistics against the lab's published numbers and cases worked by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import wilcoxon

from rehabpm.study.statistics import compare_controllers, friedman, paired_values, wilcoxon_pair


def lab_case() -> tuple[np.ndarray, np.ndarray]:
    """12 paired RMSEs (m) where LABC beats the PID in every run, by varied margins."""
    rng = np.random.default_rng(16)
    pid = rng.uniform(2e-3, 3e-3, 12)
    return pid, pid - rng.uniform(0.2e-3, 1.0e-3, 12)


def test_labc_always_better_than_pid_in_12_runs_gives_the_labs_w_78_p_0_0005_r_0_88():
    pid, labc = lab_case()
    result = wilcoxon_pair(pid, labc, alpha=0.05 / 12)
    assert result["w_plus"] == 78.0  # 1 + 2 + ... + 12, the maximum
    assert result["w_minus"] == 0.0
    assert result["p_value"] == 2.0 / 2**12  # both all-positive and all-negative sign patterns
    assert round(result["p_value"], 4) == 0.0005
    # z = (78 − 39) / sqrt(12·13·25 / 24) = 39 / sqrt(162.5): the normal approximation.
    assert result["z"] == pytest.approx(39.0 / math.sqrt(162.5), rel=1e-12)
    assert round(result["r"], 2) == 0.88
    # The exact p-value's normal quantile would give r = 1.01, not the lab's 0.88.
    assert result["z_from_p"] == pytest.approx(3.4871, abs=1e-4)
    assert round(result["r_from_p"], 2) == 1.01
    assert result["power"] > 0.99


def test_the_sign_follows_the_pair_order():
    pid, labc = lab_case()
    result = wilcoxon_pair(labc, pid)
    assert (result["w_plus"], result["w_minus"]) == (0.0, 78.0)
    assert result["z"] < 0 and round(result["r"], 2) == 0.88
    assert result["mean_difference"] < 0 and result["ci95"][1] < 0


def test_zero_differences_are_dropped_as_scipy_does():
    a = np.arange(1.0, 13.0)
    b = a - np.r_[0.0, np.arange(1.0, 12.0)]
    result = wilcoxon_pair(a, b)
    assert result["n"] == 11
    assert result["w_plus"] == 66.0
    assert result["p_value"] == 2.0 / 2**11
    assert result["p_value"] == wilcoxon(a - b, method="exact").pvalue


def test_friedman_on_a_case_worked_by_hand():
    # Four runs (blocks), three controllers; ranks within each run:
    # (1 2 3), (1 3 2), (2 1 3), (1 2 3): rank sums R = 5, 8, 11.
    a = [0.1, 0.1, 0.2, 0.1]
    b = [0.2, 0.3, 0.1, 0.2]
    c = [0.3, 0.2, 0.3, 0.3]
    # chi2 = 12 / (N k (k + 1)) sum R^2 − 3 N (k + 1) = 12 / 48 · 210 − 48 = 4.5, 2 dof.
    result = friedman([a, b, c])
    assert result["statistic"] == pytest.approx(4.5, rel=1e-12)
    assert result["p_value"] == pytest.approx(math.exp(-4.5 / 2), rel=1e-12)  # chi2(2) tail
    assert (result["k"], result["n"]) == (3, 4)


def test_friedman_with_one_controller_always_best_worst_middle():
    # R = 4, 8, 12: chi2 = 12 / 48 · 224 − 48 = 8.
    result = friedman([[1, 2, 3, 4], [2, 3, 4, 5], [3, 4, 5, 6]])
    assert result["statistic"] == pytest.approx(8.0, rel=1e-12)
    assert result["p_value"] == pytest.approx(math.exp(-4.0), rel=1e-12)


def test_the_bootstrap_interval_contains_the_true_mean_difference_and_is_seeded():
    rng = np.random.default_rng(7)
    true_difference = 0.4e-3
    a = rng.uniform(2e-3, 3e-3, 12)
    noise = rng.normal(0.0, 0.3e-3, 12)
    # Centred noise, so the sample's mean is the true one (a single random sample misses
    # it 5 % of the time: the next test checks that rate).
    b = a - (true_difference + noise - noise.mean())
    first = wilcoxon_pair(a, b, seed=3)
    low, high = first["ci95"]
    assert low < true_difference < high
    assert low < first["mean_difference"] < high
    assert wilcoxon_pair(a, b, seed=3)["ci95"] == first["ci95"]
    assert wilcoxon_pair(a, b, seed=4)["ci95"] != first["ci95"]


def test_the_bootstrap_covers_the_mean_in_about_95_percent_of_samples():
    rng = np.random.default_rng(11)
    covered = 0
    trials = 200
    for k in range(trials):
        d = rng.normal(1.0, 1.0, 12)
        low, high = wilcoxon_pair(d, np.zeros(12), seed=k, power_resamples=10)["ci95"]
        covered += low < 1.0 < high
    # BCa at n = 12 under-covers a little; 200 trials: standard error 1.5 %.
    assert 0.85 <= covered / trials <= 0.99


def test_the_power_agrees_with_an_independent_monte_carlo():
    # Differences with mean exactly 1 and standard deviation exactly 1 (effect size 1).
    d = np.random.default_rng(5).normal(size=12)
    d = 1.0 + (d - d.mean()) / d.std(ddof=1)
    ours = wilcoxon_pair(d, np.zeros(12), alpha=0.05)["power"]
    draws = np.random.default_rng(99).normal(1.0, 1.0, size=(20000, 12))
    reference = np.mean(wilcoxon(draws, axis=1, method="exact").pvalue < 0.05)
    # Monte Carlo errors: 0.011 (2000 draws) and 0.003 (20 000): four standard errors.
    assert abs(ours - reference) < 0.045
    assert 0.7 < reference < 0.95  # the t test's power at effect size 1, n = 12, is 0.88


def three_controllers() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2)
    pid = rng.uniform(2e-3, 3e-3, (12, 4))
    ctc = pid - rng.uniform(0.1e-3, 0.5e-3, (12, 4))
    labc = ctc - rng.uniform(0.1e-3, 0.5e-3, (12, 4))
    return {"pid": pid, "ctc": ctc, "labc": labc}


def test_compare_controllers_corrects_over_3_pairs_and_4_joints_and_is_json_able():
    stats = compare_controllers(three_controllers())
    assert stats["comparisons"] == 12
    assert stats["alpha_corrected"] == pytest.approx(0.05 / 12)
    assert round(stats["alpha_corrected"], 4) == 0.0042
    assert [(w["a"], w["b"]) for w in stats["wilcoxon"][::4]] == [
        ("pid", "ctc"),
        ("pid", "labc"),
        ("ctc", "labc"),
    ]
    assert len(stats["wilcoxon"]) == 12 and len(stats["friedman"]) == 4
    for row in stats["wilcoxon"]:
        assert row["w_plus"] == 78.0 and row["significant"]  # 0.00049 < 0.0042
        assert row["p_bonferroni"] == pytest.approx(12 * 2.0 / 2**12)
    for row in stats["friedman"]:
        # Always ranked the same: R = 36, 24, 12, chi2 = 12 / 144 · 2016 − 144 = 24.
        assert row["statistic"] == pytest.approx(24.0)
    assert json.loads(json.dumps(stats)) == stats


def test_two_controllers_have_no_friedman_and_4_comparisons():
    values = three_controllers()
    stats = compare_controllers({"pid": values["pid"], "labc": values["labc"]})
    assert stats["friedman"] is None
    assert stats["alpha_corrected"] == pytest.approx(0.05 / 4)


def test_paired_values_reads_study_json_runs_by_their_pair_index():
    values = three_controllers()
    runs = [
        {
            "controller": name,
            "run": k,
            "seed": 100 + k,
            "metrics": {"rmse_m": list(values[name][k])},
        }
        for k in reversed(range(12))
        for name in values
    ]
    paired = paired_values(runs, "rmse_m")
    for name in values:
        np.testing.assert_array_equal(paired[name], values[name])
    with pytest.raises(ValueError, match="not paired"):
        paired_values(runs[:-1], "rmse_m")
    with pytest.raises(ValueError, match="twice"):
        paired_values(runs + runs[:1], "rmse_m")


def test_identical_runs_give_p_1_not_an_error():
    result = wilcoxon_pair([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert (result["n"], result["p_value"], result["r"], result["ci95"]) == (0, 1.0, 0.0, [0, 0])
    assert "every paired difference is zero" in result["note"]
    # In a comparison, such a pair is simply not significant.
    same = np.tile([[1.0, 2.0, 3.0, 4.0]], (6, 1))
    other = same + np.arange(1, 7)[:, None] * 0.1
    out = compare_controllers({"a": same, "b": same.copy(), "c": other})
    rows = [r for r in out["wilcoxon"] if (r["a"], r["b"]) == ("a", "b")]
    assert len(rows) == 4
    assert all(not r["significant"] and r["p_value"] == 1.0 for r in rows)
    assert all(r["p_value"] < 0.05 for r in out["wilcoxon"] if (r["a"], r["b"]) == ("a", "c"))


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="differ in length"):
        friedman([[1, 2, 3], [1, 2], [3, 4, 5]])
    with pytest.raises(ValueError, match="at least 3"):
        friedman([[1, 2, 3], [1, 2, 4]])
    with pytest.raises(ValueError, match="NaN"):
        wilcoxon_pair([1.0, float("nan")], [1.0, 2.0])
    with pytest.raises(ValueError, match="number of runs"):
        compare_controllers({"a": np.ones((12, 4)), "b": np.ones((11, 4))})
