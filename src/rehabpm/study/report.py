"""The controller study's report: ``report.html`` and ``table.tex`` from ``study.json``.

Pure rendering: everything comes from the study dict (:func:`rehabpm.study.engine.run_study`'s
result, or ``study.json`` read back), so the same study gives the same bytes. The
figures are inline SVG (matplotlib, Agg-free vector output, text kept as text,
element ids from a fixed salt, no date): the page needs nothing from elsewhere.

Beside the twin's numbers it shows the lab's published real-robot results
(``study["lab"]``, :data:`rehabpm.study.runs.LAB_RESULTS`) with their attribution
(its ``source``: Scaglia, Vallés, Díaz-Rodríguez, Pulloquinga, Zamora-Ortiz,
Valera, Mechanics Based Design of Structures and Machines, 2025; data
Lab-Robotica-UPV, CC BY 4.0).
"""

from __future__ import annotations

import html
import io
import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from rehabpm.kinematics import JOINT_NAMES

__all__ = [
    "REPORT_FILE",
    "TABLE_FILE",
    "figures",
    "latex_table",
    "render_html",
    "write_report",
]

REPORT_FILE = "report.html"
TABLE_FILE = "table.tex"
MM_PER_M = 1e3
_SVG_STYLE = {"svg.hashsalt": "rehabpm-study", "svg.fonttype": "none"}
"""Deterministic SVG: ids from a fixed salt; text as ``<text>`` (searchable, small)."""
_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


# --------------------------------------------------------------------------- #
# What the study holds
# --------------------------------------------------------------------------- #


def _controllers(study: Mapping) -> list[str]:
    return list(study["settings"]["controllers"])


def _completed(study: Mapping, controller: str) -> list[Mapping]:
    return [
        e
        for e in study["runs"]
        if e["controller"] == controller and e.get("status") == "completed" and e.get("metrics")
    ]


def _per_joint(study: Mapping, controller: str, metric: str, scale: float = 1.0) -> np.ndarray:
    """``(runs, 4)`` of one metric over a controller's completed runs (missing: NaN)."""
    rows = [
        [np.nan if v is None else float(v) * scale for v in e["metrics"][metric]]
        for e in _completed(study, controller)
    ]
    return np.array(rows, dtype=float).reshape(-1, len(JOINT_NAMES))


def _rmse_stats(study: Mapping) -> Mapping | None:
    result = study["statistics"]["metrics"].get("rmse_m")
    return None if result is None or "error" in result else result


def _pair_row(stats: Mapping | None, a: str, b: str, joint: str) -> Mapping | None:
    """The Wilcoxon row of the pair ``{a, b}`` on ``joint``, in whichever order it was made."""
    if stats is None:
        return None
    for row in stats["wilcoxon"]:
        if row["joint"] == joint and {row["a"], row["b"]} == {a, b}:
            return row
    return None


def _mean_sd(values: np.ndarray) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return math.nan, math.nan
    return float(np.mean(finite)), float(np.std(finite, ddof=1)) if finite.size > 1 else math.nan


def _fmt(value: object, digits: int = 3) -> str:
    if isinstance(value, list | tuple):
        return ", ".join(_fmt(v, digits) for v in value)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _scaled(value: float | None, scale: float) -> float | None:
    return None if value is None else value * scale


def _pm(mean: float, sd: float, digits: int = 3, sep: str = " ± ") -> str:
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" + (f"{sep}{sd:.{digits}f}" if math.isfinite(sd) else "")


# --------------------------------------------------------------------------- #
# Figures (inline SVG)
# --------------------------------------------------------------------------- #


def _svg(fig: Figure) -> str:
    buffer = io.StringIO()
    with matplotlib.rc_context(_SVG_STYLE):
        fig.savefig(buffer, format="svg", metadata={"Date": None}, bbox_inches="tight")
    text = buffer.getvalue()
    return text[text.index("<svg") :]  # inline: without the XML declaration and doctype


def _box_figure(study: Mapping) -> Figure:
    controllers = _controllers(study)
    fig = Figure(figsize=(10, 3.2), layout="constrained")
    axes = fig.subplots(1, len(JOINT_NAMES))
    for j, (ax, joint) in enumerate(zip(axes, JOINT_NAMES, strict=True)):
        data = []
        for name in controllers:
            column = _per_joint(study, name, "rmse_m", MM_PER_M)[:, j]
            data.append(column[np.isfinite(column)])
        ax.boxplot(data)
        ax.set_xticks(range(1, len(controllers) + 1), [c.upper() for c in controllers])
        ax.set_title(joint)
        ax.tick_params(axis="x", labelrotation=45)
        if j == 0:
            ax.set_ylabel("RMSE (mm)")
    fig.suptitle("RMSE per joint and controller (one point per run)")
    return fig


def _forest_figure(study: Mapping) -> Figure:
    stats = _rmse_stats(study)
    rows = [] if stats is None else list(stats["wilcoxon"])
    fig = Figure(figsize=(7, 0.28 * max(len(rows), 4) + 1.2), layout="constrained")
    ax = fig.subplots()
    for i, row in enumerate(rows):
        y = len(rows) - 1 - i
        mean = row["mean_difference"] * MM_PER_M
        ci = row.get("ci95") or [None, None]
        if ci[0] is not None and ci[1] is not None:
            ax.plot([ci[0] * MM_PER_M, ci[1] * MM_PER_M], [y, y], color="0.3", linewidth=1.5)
        significant = bool(row.get("significant"))
        ax.plot(
            [mean], [y], marker="D" if significant else "o",
            color="#d62728" if significant else "#1f77b4",
            markerfacecolor="#d62728" if significant else "white",
        )  # fmt: skip
    ax.axvline(0.0, color="0.5", linestyle="--", linewidth=1)
    ax.set_yticks(
        range(len(rows)),
        [f"{r['a'].upper()} − {r['b'].upper()}, {r['joint']}" for r in reversed(rows)],
    )
    ax.set_xlabel("mean paired RMSE difference (mm), bootstrap 95 % CI")
    ax.set_title("paired differences; filled diamonds: significant (Bonferroni)")
    return fig


def _tradeoff_figure(study: Mapping) -> Figure:
    controllers = _controllers(study)
    fig = Figure(figsize=(10, 3.2), layout="constrained")
    axes = fig.subplots(1, len(JOINT_NAMES))
    for j, (ax, joint) in enumerate(zip(axes, JOINT_NAMES, strict=True)):
        for i, name in enumerate(controllers):
            rmse = _per_joint(study, name, "rmse_m", MM_PER_M)[:, j]
            effort = _per_joint(study, name, "tve")[:, j]
            ax.scatter(effort, rmse, s=14, color=_COLOURS[i % len(_COLOURS)], label=name.upper())
        ax.set_title(joint)
        ax.set_xlabel("TVE (V s)")
        if j == 0:
            ax.set_ylabel("RMSE (mm)")
    axes[-1].legend(fontsize="small")
    fig.suptitle("accuracy against effort: RMSE versus TVE, one point per run")
    return fig


def figures(study: Mapping) -> dict[str, str]:
    """The report's figures as inline SVG text: ``box``, ``forest``, ``tradeoff``."""
    made = {}
    for name, build in (
        ("box", _box_figure),
        ("forest", _forest_figure),
        ("tradeoff", _tradeoff_figure),
    ):
        made[name] = _svg(build(study))
    return made


# --------------------------------------------------------------------------- #
# The lab's numbers beside the twin's
# --------------------------------------------------------------------------- #


def _flatten(value: object, prefix: str = "") -> list[tuple[str, object]]:
    if isinstance(value, Mapping):
        rows = []
        for key, item in value.items():
            rows += _flatten(item, f"{prefix}.{key}" if prefix else str(key))
        return rows
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        rows = []
        for i, item in enumerate(value):
            rows += _flatten(item, f"{prefix}[{i}]")
        return rows
    return [(prefix, value)]


def _twin_cartesian(study: Mapping, controller: str) -> dict[str, tuple[float, float, int]]:
    """Mean, sd and count of the twin's Cartesian RMSE (``x_mm``, ``z_mm``, ``yaw_mrad``)."""
    out = {}
    runs = _completed(study, controller)
    for key in ("x_mm", "z_mm", "yaw_mrad"):
        values = np.array(
            [
                float(e["metrics"]["cartesian_rmse"][key])
                for e in runs
                if isinstance(e["metrics"].get("cartesian_rmse"), Mapping)
                and e["metrics"]["cartesian_rmse"].get(key) is not None
            ],
            dtype=float,
        )
        mean, sd = _mean_sd(values)
        out[key] = (mean, sd, int(values.size))
    return out


def _lab_pm(pair: object) -> str:
    """The lab's ``[mean, sd]`` as ``mean ± sd``."""
    if isinstance(pair, list | tuple) and len(pair) == 2 and None not in pair:
        return f"{pair[0]:.2f} ± {pair[1]:.2f}"
    return _fmt(pair)


def _twin_vs_lab(study: Mapping) -> str:
    """The twin's LABC-vs-PID test on q13 and LABC's Cartesian RMSE beside the lab's."""
    controllers = _controllers(study)
    lab = study.get("lab") or {}
    test = lab.get("wilcoxon_labc_vs_pid_q13") or {}
    capture = lab.get("motion_capture_labc") or {}
    rmse = capture.get("rmse") or {}
    twin: dict[str, str] = {}
    row = None
    if "labc" in controllers and "pid" in controllers:
        row = _pair_row(_rmse_stats(study), "pid", "labc", "q13")
    if row is not None:
        # The lab's W is the rank sum of the pairs in which LABC's RMSE is the smaller.
        twin["w"] = _fmt(row["w_plus"] if row["a"] == "pid" else row["w_minus"])
        twin["p"] = _fmt(row["p_value"])
        twin["r"] = _fmt(row["r"], 2)
        twin["n"] = _fmt(row["n"])
    if "labc" in controllers:
        for key, (mean, sd, count) in _twin_cartesian(study, "labc").items():
            twin[key] = _pm(mean, sd, 2)
            twin["cartesian_runs"] = _fmt(count)
    rows = [
        ("LABC vs PID, q13 RMSE: Wilcoxon W", "w", _fmt(test.get("w"))),
        ("LABC vs PID, q13 RMSE: exact p", "p", _fmt(test.get("p"))),
        ("LABC vs PID, q13 RMSE: effect size r", "r", _fmt(test.get("r"))),
        ("paired runs", "n", _fmt(lab.get("runs_per_controller"))),
        ("LABC Cartesian RMSE x (mm), mean ± sd", "x_mm", _lab_pm(rmse.get("x_mm"))),
        ("LABC Cartesian RMSE z (mm), mean ± sd", "z_mm", _lab_pm(rmse.get("z_mm"))),
        ("LABC Cartesian RMSE yaw (mrad), mean ± sd", "yaw_mrad", _lab_pm(rmse.get("yaw_mrad"))),
        ("runs with a Cartesian RMSE", "cartesian_runs", _fmt(capture.get("valid_runs"))),
    ]
    parts = [
        "<h2 id='twin-vs-robot'>The twin beside the real robot</h2>",
        "<p>How far the twin is from the robot: the same protocol's numbers, the twin's "
        "from this study, the robot's as the lab published them (its Cartesian RMSE from "
        "motion capture; the twin's from its true pose).</p>",
        "<table><tr><th>quantity</th><th>twin (this study)</th><th>real robot (lab)</th></tr>",
    ]
    for label, key, published in rows:
        parts.append(
            f"<tr><td>{html.escape(label)}</td><td>{html.escape(twin.get(key, '–'))}</td>"
            f"<td>{html.escape(published)}</td></tr>"
        )
    parts.append("</table>")
    parts.append("<details><summary>Everything the lab published that the study keeps</summary>")
    parts.append("<table><tr><th>key</th><th>value</th></tr>")
    for key, value in _flatten(lab):
        parts.append(f"<tr><td>{html.escape(key)}</td><td>{html.escape(_fmt(value))}</td></tr>")
    parts.append("</table></details>")
    source = lab.get("source", "not given")
    parts.append(
        f"<p class='attribution'>Source of the real-robot numbers: {html.escape(source)}.</p>"
    )
    return "\n".join(parts)


# --------------------------------------------------------------------------- #
# Tables
# --------------------------------------------------------------------------- #


_UNITS = {"rmse_m": ("RMSE", "mm", MM_PER_M), "max_error_m": ("MaxError", "mm", MM_PER_M),
          "iae_m_s": ("IAE", "mm s", MM_PER_M), "tve": ("TVE", "V s", 1.0),
          "tvc": ("TVC", "V", 1.0)}  # fmt: skip
"""How the report shows each per-joint metric: name, unit, factor from ``study.json``'s SI."""

_DESCRIPTIVE = {"lag_s": ("lag", "ms", 1e3), "hf_share": ("power above 50 Hz", "%", 100.0),
                "hf_rms": ("RMS above 50 Hz", "mV", 1e3)}  # fmt: skip
"""Per-joint metrics shown but not tested: the lag and the command's spectrum above 50 Hz
(none when the command is sampled at 100 Hz: it has no band above its Nyquist frequency)."""


def _summary_table(study: Mapping) -> str:
    rows = ["<table><tr><th>controller</th><th>metric</th>"]
    rows[0] += "".join(f"<th>{j}</th>" for j in JOINT_NAMES) + "</tr>"
    for name in _controllers(study):
        for metric, (label, unit, scale) in {**_UNITS, **_DESCRIPTIVE}.items():
            label = f"{label} ({unit})"
            if any(metric not in e["metrics"] for e in _completed(study, name)):
                continue
            values = _per_joint(study, name, metric, scale)
            cells = "".join(f"<td>{_pm(*_mean_sd(values[:, j]))}</td>" for j in range(4))
            rows.append(f"<tr><td>{html.escape(name.upper())}</td><td>{label}</td>{cells}</tr>")
    rows.append("</table>")
    return "\n".join(rows)


def _statistics_tables(study: Mapping) -> str:
    statistics = study["statistics"]
    parts = [
        f"<p>Complete pairs used: {len(statistics['paired_runs'])}; excluded pairs "
        f"(a run of some controller did not complete): "
        f"{html.escape(', '.join(map(str, statistics['excluded_runs'])) or 'none')}.</p>"
    ]
    for metric, result in statistics["metrics"].items():
        parts.append(f"<h3>{html.escape(metric)}</h3>")
        if "error" in result:
            parts.append(f"<p>No tests: {html.escape(result['error'])}</p>")
            continue
        parts.append(
            f"<p>{result['n_runs']} paired runs, {result['comparisons']} comparisons, "
            f"α = {_fmt(result['alpha'])}, Bonferroni α = {_fmt(result['alpha_corrected'])}.</p>"
        )
        if result.get("friedman"):
            parts.append("<table><tr><th>joint</th><th>Friedman χ²</th><th>p</th><th>k</th></tr>")
            for row in result["friedman"]:
                parts.append(
                    f"<tr><td>{row['joint']}</td><td>{_fmt(row['statistic'])}</td>"
                    f"<td>{_fmt(row['p_value'])}</td><td>{row['k']}</td></tr>"
                )
            parts.append("</table>")
        _, unit, scale = _UNITS.get(metric, (metric, "SI", 1.0))
        header = ("pair (a − b)", "joint", "W+", "W−", "n", "p", "p Bonferroni", "significant",
                  "r", f"mean a − b ({unit})", f"95 % CI ({unit})", "power")  # fmt: skip
        parts.append("<table><tr>" + "".join(f"<th>{h}</th>" for h in header) + "</tr>")
        for row in result["wilcoxon"]:
            ci = row.get("ci95") or [None, None]
            cells = (
                f"{row['a'].upper()} − {row['b'].upper()}", row["joint"], _fmt(row["w_plus"]),
                _fmt(row["w_minus"]), _fmt(row["n"]), _fmt(row["p_value"]),
                _fmt(row["p_bonferroni"]), _fmt(row["significant"]), _fmt(row["r"], 2),
                _fmt(_scaled(row["mean_difference"], scale)),
                f"[{_fmt(_scaled(ci[0], scale))}, {_fmt(_scaled(ci[1], scale))}]",
                _fmt(row["power"], 2),
            )  # fmt: skip
            mark = " class='significant'" if row["significant"] else ""
            parts.append(
                f"<tr{mark}>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"
            )
        parts.append("</table>")
        if result.get("warnings"):
            notes = "; ".join(result["warnings"])
            parts.append(f"<p class='note'>scipy warned: {html.escape(notes)}</p>")
    return "\n".join(parts)


def _runs_table(study: Mapping) -> str:
    rows = [
        "<table><tr><th>controller</th><th>run</th><th>seed</th><th>status</th>"
        "<th>worker</th><th>recording</th>"
        + "".join(f"<th>RMSE {j} (mm)</th>" for j in JOINT_NAMES)
        + "</tr>"
    ]
    for e in study["runs"]:
        metrics = e.get("metrics") or {}
        rmse = metrics.get("rmse_m") or [None] * len(JOINT_NAMES)
        cells = "".join(f"<td>{'–' if v is None else f'{v * MM_PER_M:.3f}'}</td>" for v in rmse)
        link = html.escape(e["recording"], quote=True)
        status = e.get("status") or "–"
        if e.get("error"):
            status = f"{status}: {e['error']}"
        rows.append(
            f"<tr><td>{html.escape(e['controller'].upper())}</td><td>{e['run']}</td>"
            f"<td>{e['seed']}</td><td>{html.escape(str(status))}</td>"
            f"<td>{html.escape(str(e.get('worker') or '–'))}</td>"
            f"<td><a href='{link}'>{html.escape(e['recording'])}</a></td>{cells}</tr>"
        )
    rows.append("</table>")
    return "\n".join(rows)


def _settings_table(study: Mapping) -> str:
    rows = ["<table>"]
    for key, value in study["settings"].items():
        text = ", ".join(map(str, value)) if isinstance(value, list) else _fmt(value, 6)
        rows.append(f"<tr><th>{html.escape(key)}</th><td>{html.escape(text)}</td></tr>")
    rows.append("</table>")
    return "\n".join(rows)


_CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;
padding:2px 6px;font-size:0.85em;text-align:left}tr.significant td{background:#fde8e8}
figure{margin:1em 0}figure svg{max-width:100%;height:auto}
.attribution,.note{font-size:0.85em;color:#555}"""


def render_html(study: Mapping) -> str:
    """``report.html``'s text: figures, tables, links to the recordings, the lab's numbers."""
    made = figures(study)
    captions = {
        "box": "RMSE per joint and controller.",
        "forest": "Mean paired RMSE difference per pair and joint with its bootstrap 95 % "
        "confidence interval; filled diamonds are significant after Bonferroni.",
        "tradeoff": "The trade-off between accuracy (RMSE) and effort (TVE).",
    }
    settings = study["settings"]
    body = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        "<title>rehabpm controller study</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>Controller study on the digital twin</h1>",
        f"<p>{len(settings['controllers'])} controllers "
        f"({html.escape(', '.join(c.upper() for c in settings['controllers']))}), "
        f"{settings['runs']} paired runs each, robot {html.escape(str(settings['robot']))}, "
        f"trajectory {html.escape(str(settings['trajectory']))}, "
        f"{_fmt(settings['rate_hz'])} Hz. Protocol of the lab's study on the real robot "
        "(attribution below).</p>",
        "<h2>Settings</h2>",
        _settings_table(study),
        "<h2>Per-run metrics, mean ± sd over the completed runs</h2>",
        _summary_table(study),
    ]
    for name, svg in made.items():
        body.append(
            f"<figure id='figure-{name}'>{svg}<figcaption>{captions[name]}</figcaption></figure>"
        )
    body += [
        _twin_vs_lab(study),
        "<h2>Statistics</h2>",
        _statistics_tables(study),
        "<h2>Runs</h2>",
        "<p>Links point at each run's recording (a rosbag2 MCAP folder) beside this file.</p>",
        _runs_table(study),
        "</body></html>",
    ]
    return "\n".join(body) + "\n"


def _latex_escape(text: str) -> str:
    for char, repl in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"),
                       ("#", r"\#"), ("$", r"\$")):  # fmt: skip
        text = text.replace(char, repl)
    return text


def _latex_p(p: float) -> str:
    return f"{p:.1e}".replace("e-0", "e-") if p < 1e-3 else f"{p:.3f}"


def latex_table(study: Mapping) -> str:
    """``table.tex``: booktabs table of RMSE per joint and controller in mm (mean ± sd) and
    the exact Wilcoxon p of each controller against the baseline (the paper's PID when it
    is in the study, else the first controller), ``*`` when significant after Bonferroni."""
    controllers = _controllers(study)
    reference = "pid" if "pid" in controllers else controllers[0]
    stats = _rmse_stats(study)
    n = len(study["statistics"]["paired_runs"])
    joints = " & ".join(rf"\multicolumn{{2}}{{c}}{{$q_{{{j[1:]}}}$}}" for j in JOINT_NAMES)
    rules = " ".join(rf"\cmidrule(lr){{{2 + 2 * i}-{3 + 2 * i}}}" for i in range(len(JOINT_NAMES)))
    marks = (
        "no Wilcoxon test could be made"
        if stats is None
        else rf"$^{{*}}$: significant at the Bonferroni $\alpha = {stats['alpha_corrected']:.4f}$"
    )
    lines = [
        "% rehabpm study controllers: RMSE per joint (mm), generated from study.json",
        r"\begin{table}[htbp]",
        r"\centering",
        rf"\caption{{Joint RMSE (mm, mean $\pm$ sd over {n} paired runs) on the digital twin, "
        rf"and the exact Wilcoxon $p$ against {_latex_escape(reference.upper())}; {marks}.}}",
        r"\label{tab:rehabpm-study-rmse}",
        r"\begin{tabular}{l" + "rr" * len(JOINT_NAMES) + "}",
        r"\toprule",
        rf"Controller & {joints} \\",
        rules,
        " & " + " & ".join(["RMSE & $p$"] * len(JOINT_NAMES)) + r" \\",
        r"\midrule",
    ]
    for name in controllers:
        values = _per_joint(study, name, "rmse_m", MM_PER_M)
        cells = []
        for j, joint in enumerate(JOINT_NAMES):
            cells.append(_pm(*_mean_sd(values[:, j]), 2, r" $\pm$ ").replace("–", "--"))
            row = None if name == reference else _pair_row(stats, name, reference, joint)
            if row is None:
                cells.append("--")
            else:
                mark = "$^{*}$" if row["significant"] else ""
                cells.append(f"{_latex_p(row['p_value'])}{mark}")
        lines.append(f"{_latex_escape(name.upper())} & " + " & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write_report(study: Mapping, out: str | Path) -> list[Path]:
    """Write ``out/report.html`` and ``out/table.tex`` from ``study``; their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = out / REPORT_FILE
    report.write_text(render_html(study), encoding="utf-8")
    tex = out / TABLE_FILE
    tex.write_text(latex_table(study), encoding="utf-8")
    return [report, tex]
