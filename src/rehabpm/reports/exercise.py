"""An exercise's figures and ``report.html``: knee angle, interaction force, knee load.

Reads the arrays of the exercise's recording (``read_arrays``' topics) and its
``experiment.json`` and ``metrics.json`` contents; matplotlib with Agg only. The
metrics and the settings are shown as a person reads them (:mod:`.readable`: labels,
units, rounded values, no JSON); ``metrics.json`` keeps the full precision.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rehabpm.reports.readable import metric_rows, readable_html

__all__ = [
    "EXERCISE_FIGURES",
    "metrics_table_html",
    "write_exercise_figures",
    "write_exercise_report",
]

EXERCISE_FIGURES = {
    "knee_angle.png": "The leg's angles (leg model on the measured pose; the twin's truth dashed)",
    "interaction_force.png": "The interaction wrench the admittance integrates ({f})",
    "knee_load.png": "The knee load: estimate against the twin's truth (shank frame)",
}


def _time(topic) -> np.ndarray:
    return (topic.stamp_ns - topic.stamp_ns[0]) * 1e-9


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _wrench_figure(topic, truth, path: Path, title: str, forces, moments) -> Path:
    """Force and moment of a WrenchStamped topic against time (the truth dashed)."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for ax, field, names in ((axes[0], "force", forces), (axes[1], "torque", moments)):
        for k, name in enumerate(names):
            line = ax.plot(_time(topic), topic.fields[field][:, k], label=name, lw=0.9)[0]
            if truth is not None:
                ax.plot(_time(truth), truth.fields[field][:, k], "--", color=line.get_color(),
                        lw=0.7)  # fmt: skip
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel("force (N)")
    axes[1].set_ylabel("moment (N m)")
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(f"{EXERCISE_FIGURES[path.name]} — {title}", fontsize=9)
    return _save(fig, path)


def write_exercise_figures(arrays: Mapping, folder: str | Path, *, title: str = "") -> list[Path]:
    """The three figures of an exercise's recording, in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    legs = arrays.get("/patient/joint_states")
    truth = arrays.get("/twin/patient/joint_states")
    fig, ax = plt.subplots(figsize=(9, 4))
    if legs is not None:
        for k, name in enumerate(legs.names):
            line = ax.plot(_time(legs), np.degrees(legs.fields["position"][:, k]), label=name)[0]
            if truth is not None:
                ax.plot(_time(truth), np.degrees(truth.fields["position"][:, k]), "--",
                        color=line.get_color(), lw=0.8)  # fmt: skip
    ax.set_ylabel("angle (deg)")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{EXERCISE_FIGURES['knee_angle.png']} — {title}", fontsize=9)
    written.append(_save(fig, folder / "knee_angle.png"))

    written.append(_wrench_figure(
        arrays["/wrench"], None, folder / "interaction_force.png", title,
        ("Fx", "Fy", "Fz"), ("Mx", "My", "Mz"),
    ))  # fmt: skip
    knee = arrays.get("/patient/knee_load")
    if knee is not None:
        written.append(_wrench_figure(
            knee, arrays.get("/twin/patient/knee_load"), folder / "knee_load.png", title,
            ("shear x", "y", "axial z"), ("Mx", "My (flexion)", "Mz (rotation)"),
        ))  # fmt: skip
    return written


def metrics_table_html(metrics: Mapping) -> str:
    """The metrics as an HTML table: a heading row per group, ``label | value`` rows."""
    rows, group = [], None
    for row in metric_rows(metrics):
        if row.group != group:
            group = row.group
            rows.append(f"<tr><th colspan='2'>{html.escape(group)}</th></tr>")
        rows.append(f"<tr><td>{html.escape(row.label)}</td><td>{html.escape(row.value)}</td></tr>")
    return f"<table class='metrics'>{''.join(rows)}</table>"


SETTINGS_SHOWN = {
    "parameters": "the exercise's parameters",
    "admittance": "admittance (mass kg, damping N s/m, stiffness N/m; x, z, pitch, yaw)",
    "limits": "the patient's safety limits",
    "seat": "the seat and the foot's placement",
}


def write_exercise_report(
    out: str | Path, arrays: Mapping, experiment: Mapping, metrics: Mapping
) -> Path:
    """``out/report.html`` (figures embedded) and the figures under ``out/figures``."""
    out = Path(out)
    title = (
        f"{experiment['exercise']} ({experiment['mode']}), patient {experiment['patient']['code']}"
    )
    figures = write_exercise_figures(arrays, out / "figures", title=title)
    images = "".join(
        f"<figure><img src='data:image/png;base64,{base64.b64encode(p.read_bytes()).decode()}'>"
        f"<figcaption>{html.escape(EXERCISE_FIGURES[p.name])}</figcaption></figure>"
        for p in figures
    )
    settings = "".join(
        f"<tr><td>{html.escape(label)}</td><td>{readable_html(experiment[key])}</td></tr>"
        for key, label in SETTINGS_SHOWN.items()
        if key in experiment
    )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>body{{font-family:sans-serif;margin:2em}}"
        "td,th{padding:2px 8px;border-bottom:1px solid #ddd;text-align:left;vertical-align:top}"
        "ul,ol{margin:0;padding-left:1.2em}img{max-width:100%}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><p>Robot {html.escape(experiment['robot'])}, "
        f"status {html.escape(str(experiment['status']))}.</p>"
        f"<h2>Metrics</h2>{metrics_table_html(metrics)}<h2>Figures</h2>{images}"
        f"<h2>Settings</h2><table>{settings}</table></body></html>\n"
    )
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path
