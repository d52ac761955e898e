"""The study's report and LaTeX table, rendered from a study dict built by hand.

A renderer test: no run, no cluster. The runs' metrics are arrays made here (LABC's
q13 RMSE below PID's in all 12 pairs, as on the lab's robot), the statistics are
``compare_controllers`` on them, and the page and the table must show those numbers,
every figure, every controller and joint, and the lab's published results with their
attribution, the same bytes every time.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from rehabpm.kinematics import JOINT_NAMES
from rehabpm.study.metrics import METRIC_KEYS
from rehabpm.study.report import latex_table, render_html, write_report
from rehabpm.study.runs import LAB_RESULTS
from rehabpm.study.statistics import compare_controllers

CONTROLLERS = ("pid", "ctc", "labc")
N_RUNS = 12


def _metrics(rng: np.random.Generator, rmse_mm: np.ndarray) -> dict:
    rmse_m = rmse_mm * 1e-3
    return {
        "rmse_m": rmse_m.tolist(),
        "max_error_m": (2.5 * rmse_m).tolist(),
        "iae_m_s": (40.0 * rmse_m).tolist(),
        "tve": rng.uniform(5.0, 9.0, 4).tolist(),
        "tvc": rng.uniform(1.0, 3.0, 4).tolist(),
        "lag_s": [0.01] * 4,
        "hf_share": [None] * 4,
        "cartesian_rmse": {"x_mm": 4.0 + rng.uniform(), "z_mm": 2.0, "yaw_mrad": 3.0},
    }


@pytest.fixture(scope="module")
def study() -> dict:
    rng = np.random.default_rng(7)
    base = {"pid": 3.0, "ctc": 2.0, "labc": 1.0}  # mm; LABC the best on every run
    runs = []
    for name in CONTROLLERS:
        for k in range(N_RUNS):
            rmse_mm = base[name] + 0.1 * k + rng.uniform(0.0, 0.05, 4)
            runs.append({
                "controller": name, "run": k, "seed": 100 + k, "status": "completed",
                "worker": f"tcp://127.0.0.1:{4000 + k % 2}",
                "recording": f"runs/{name}/{k:02d}/recording", "metrics": _metrics(rng, rmse_mm),
            })  # fmt: skip
    statistics = {"paired_runs": list(range(N_RUNS)), "excluded_runs": [], "metrics": {}}
    for metric in METRIC_KEYS:
        values = {
            name: np.array([e["metrics"][metric] for e in runs if e["controller"] == name])
            for name in CONTROLLERS
        }
        result = compare_controllers(
            values, metric=metric, bootstrap_resamples=300, power_resamples=200
        )
        statistics["metrics"][metric] = {**result, "warnings": []}
    settings = {
        "robot": "upv_5p_config1", "controllers": list(CONTROLLERS), "runs": N_RUNS,
        "rate_hz": 100.0, "duration_s": None, "trajectory": "labc_ellipse", "seed": 0,
        "scheduler": "tcp://127.0.0.1:8786", "workers": ["tcp://127.0.0.1:4000"],
    }  # fmt: skip
    return {"runs": runs, "statistics": statistics, "settings": settings, "lab": LAB_RESULTS}


def test_the_page_has_every_figure_controller_joint_and_run_link(study) -> None:
    page = render_html(study)
    for name in ("box", "forest", "tradeoff"):
        figure = re.search(rf"<figure id='figure-{name}'>(.*?)</figure>", page, re.S)
        assert figure is not None and "<svg" in figure.group(1)
        for controller in CONTROLLERS:  # the SVG keeps its text: the axes name them
            assert controller.upper() in figure.group(1)
    assert page.count("<svg") == 3
    for joint in JOINT_NAMES:
        assert f"<th>{joint}</th>" in page
    for e in study["runs"]:
        assert f"<a href='{e['recording']}'>" in page
    # Self-contained: nothing is fetched (the SVG namespace URI is not a fetch).
    assert "<script" not in page and "<link" not in page and "<img" not in page


def test_the_page_shows_the_twins_test_beside_the_labs_published_numbers(study) -> None:
    page = render_html(study)
    # Built so that LABC beats PID in all 12 pairs on q13: W = 78, p = 2 / 4096, r = 0.88,
    # the lab's own numbers; the twin's Cartesian RMSE is what _metrics made.
    section = page.split("<h2 id='twin-vs-robot'>")[1].split("<h2>")[0]
    rows = dict(re.findall(r"<tr><td>([^<]*)</td><td>([^<]*)</td><td>[^<]*</td></tr>", section))
    lab = dict(re.findall(r"<tr><td>([^<]*)</td><td>[^<]*</td><td>([^<]*)</td></tr>", section))
    assert rows["LABC vs PID, q13 RMSE: Wilcoxon W"] == "78"
    assert rows["LABC vs PID, q13 RMSE: exact p"] == "0.000488"
    assert rows["LABC vs PID, q13 RMSE: effect size r"] == "0.88"
    x_mm = [
        e["metrics"]["cartesian_rmse"]["x_mm"] for e in study["runs"] if e["controller"] == "labc"
    ]
    assert rows["LABC Cartesian RMSE x (mm), mean ± sd"] == (
        f"{np.mean(x_mm):.2f} ± {np.std(x_mm, ddof=1):.2f}"
    )
    assert lab["LABC vs PID, q13 RMSE: Wilcoxon W"] == "78"
    assert lab["LABC vs PID, q13 RMSE: exact p"] == "0.0005"
    assert lab["LABC vs PID, q13 RMSE: effect size r"] == "0.88"
    assert lab["LABC Cartesian RMSE x (mm), mean ± sd"] == "6.59 ± 1.69"
    assert lab["LABC Cartesian RMSE z (mm), mean ± sd"] == "3.17 ± 1.08"
    assert lab["LABC Cartesian RMSE yaw (mrad), mean ± sd"] == "5.51 ± 0.96"
    assert lab["runs with a Cartesian RMSE"] == "10"
    assert "Scaglia" in section and "Lab-Robotica-UPV" in section and "CC BY 4.0" in section
    assert "Mechanics Based Design of Structures and Machines, 2025" in section
    # Every Wilcoxon row the statistics call significant is highlighted, and no other.
    rmse = study["statistics"]["metrics"]["rmse_m"]
    significant = sum(
        row["significant"]
        for result in study["statistics"]["metrics"].values()
        for row in result["wilcoxon"]
    )
    assert significant >= 4  # LABC vs PID at least on every joint of the RMSE
    assert page.count("<tr class='significant'>") == significant
    assert rmse["alpha_corrected"] == pytest.approx(0.05 / 12)


def test_the_latex_table_has_one_row_per_controller_with_mean_sd_and_marked_p(study) -> None:
    tex = latex_table(study)
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    body = tex.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    assert [line.split(" & ")[0] for line in body] == ["PID", "CTC", "LABC"]
    pid = np.array([e["metrics"]["rmse_m"][0] for e in study["runs"] if e["controller"] == "pid"])
    mean, sd = pid.mean() * 1e3, pid.std(ddof=1) * 1e3
    cells = body[0].removesuffix(r" \\").split(" & ")
    assert cells[1] == rf"{mean:.2f} $\pm$ {sd:.2f}"
    assert cells[2] == "--"  # the baseline (the PID) against itself
    labc = body[2].removesuffix(r" \\").split(" & ")
    assert labc[2] == "4.9e-4$^{*}$"  # exact p = 2/4096 against the PID, below 0.05/12


def test_the_report_is_the_same_bytes_every_time(study, tmp_path) -> None:
    first = write_report(study, tmp_path / "a")
    second = write_report(study, tmp_path / "b")
    assert [p.name for p in first] == ["report.html", "table.tex"]
    for a, b in zip(first, second, strict=True):
        assert a.read_bytes() == b.read_bytes()
    assert "Date" not in first[0].read_text()  # no date in the SVG metadata


def test_the_summary_shows_the_lag_and_the_commands_spectrum_above_50_hz(study) -> None:
    page = render_html(study)
    lag = re.search(r"<tr><td>PID</td><td>lag \(ms\)</td>(.*?)</tr>", page)
    assert lag is not None and lag.group(1).count("<td>10.000 ± 0.000</td>") == 4  # 0.01 s each
    # At 100 Hz there is no band above 50 Hz: shown as missing, not as zero.
    spectrum = re.search(r"<tr><td>PID</td><td>power above 50 Hz \(%\)</td>(.*?)</tr>", page)
    assert spectrum is not None and spectrum.group(1).count("<td>–</td>") == 4
    at_1_khz = {**study, "runs": [
        {**e, "metrics": {**e["metrics"], "hf_share": [0.25, 0.5, 0.0, 0.01]}}
        for e in study["runs"]
    ]}  # fmt: skip
    row = re.search(
        r"<tr><td>LABC</td><td>power above 50 Hz \(%\)</td>(.*?)</tr>", render_html(at_1_khz)
    )
    assert row is not None
    cells = re.findall(r"<td>([^<]*)</td>", row.group(1))
    assert cells == ["25.000 ± 0.000", "50.000 ± 0.000", "0.000 ± 0.000", "1.000 ± 0.000"]
