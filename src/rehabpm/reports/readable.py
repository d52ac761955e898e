"""An exercise's metrics as a therapist reads them: labels in words, units, rounded values.

:func:`metric_rows` turns ``metrics.json``'s contents (:mod:`rehabpm.exercises.metrics`)
into rows ``(group, label, value)``: "knee flexion reached: 58-70 deg", "interaction
force: peak 18.4 N, RMS 4.6 N". ``metrics.json`` keeps the full precision; only what is
shown is rounded. A metric this module does not know yet is shown too, its label made
from its key and its unit from the key's suffix (``_deg``, ``_n``, ``_nm``, ``_s``);
nested values are written out as words (:func:`readable_text`), never as JSON.

The exercise's report (:mod:`.exercise`), the session's report
(:mod:`rehabpm.sessions.report`) and ``rehabpm exercise run`` print these same rows.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "MetricRow",
    "key_label",
    "metric_rows",
    "readable_html",
    "readable_text",
    "span_text",
]

MISSING = "–"
"""What a value not measured (``None``, NaN: JSON has no NaN) is shown as."""
JOINTS = {
    "knee_flexion": "knee flexion",
    "hip_flexion": "hip flexion",
    "knee_rotation": "knee rotation",
    "ankle_dorsiflexion": "ankle dorsiflexion",
}
"""The leg's joints in the order shown (the knee's flexion first: the exercises' aim)."""
UNIT_SUFFIXES = (
    ("_deg_s", "deg/s"), ("_m_s", "m/s"), ("_deg", "deg"), ("_nm", "N m"), ("_n", "N"),
    ("_s", "s"), ("_m", "m"), ("_kg", "kg"),
)  # fmt: skip
"""A metric key's suffix and the unit it names (longest first where one ends another)."""


@dataclass(frozen=True)
class MetricRow:
    """One line of the metrics table."""

    group: str
    label: str
    value: str


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and not math.isfinite(value))


def _fixed(value: Any, digits: int) -> str:
    """``value`` to ``digits`` decimals (no "-0"), or :data:`MISSING`."""
    if _missing(value):
        return MISSING
    return f"{round(float(value), digits) + 0.0:.{digits}f}"


def _quantity(value: Any, unit: str, digits: int = 1) -> str:
    text = _fixed(value, digits)
    return text if text == MISSING else f"{text} {unit}"


def span_text(lo: Any, hi: Any, unit: str, digits: int = 0) -> str:
    """``"58-70 deg"``; ``"-20 to -19 deg"`` when an end is negative; ``"66 deg"`` when
    both ends round to the same."""
    if _missing(lo) or _missing(hi):
        return MISSING
    a, b = _fixed(lo, digits), _fixed(hi, digits)
    if a == b:
        return f"{a} {unit}"  # held: one angle
    joiner = " to " if a.startswith("-") or b.startswith("-") else "-"
    return f"{a}{joiner}{b} {unit}"


def _percent(value: Any) -> str:
    if _missing(value):
        return MISSING
    return f"{_fixed(100.0 * value, 1 if abs(value) < 0.1 else 0)} %"


def _words(key: str) -> str:
    return key.replace("_", " ").strip()


def _unit_of(key: str) -> tuple[str, str]:
    """``(label words, unit)`` of a key by its suffix (``force_peak_n`` -> ``force peak``,
    ``N``)."""
    for suffix, unit in UNIT_SUFFIXES:
        if key.endswith(suffix):
            return _words(key[: -len(suffix)]), unit
    return _words(key), ""


def key_label(key: str) -> str:
    """A key as a label: ``duration_cap_s`` -> ``duration cap (s)``."""
    words, unit = _unit_of(key)
    return f"{words} ({unit})" if unit else words


def readable_text(value: Any, unit: str = "") -> str:
    """Any metric or setting value in words: numbers rounded (4 significant digits), lists
    joined with commas, mappings as ``key value; ...``, ``None`` as :data:`MISSING`,
    booleans as yes/no. Never JSON."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if _missing(value):
        return MISSING
    if isinstance(value, float):
        text = f"{value + 0.0:.4g}"  # + 0.0: no "-0"
        return f"{text} {unit}" if unit else text
    if isinstance(value, int):
        return f"{value} {unit}" if unit else str(value)
    if isinstance(value, Mapping):
        if not value:
            return "none"
        parts = []
        for key, item in value.items():
            words, item_unit = _unit_of(str(key))
            parts.append(f"{words} {readable_text(item, item_unit)}")
        return "; ".join(parts)
    if isinstance(value, list | tuple):
        if not value:
            return "none"
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            text = ", ".join(readable_text(v) for v in value)
            return f"{text} {unit}" if unit else text
        return "; ".join(readable_text(v, unit) for v in value)
    return str(value)


def _nested(value: Any) -> bool:
    return (isinstance(value, Mapping) and bool(value)) or (
        isinstance(value, list | tuple) and any(isinstance(v, Mapping) for v in value)
    )


def readable_html(value: Any) -> str:
    """:func:`readable_text` as HTML, a mapping or a list of mappings as nested lists (a
    program's exercises, a plan): escaped, never JSON."""
    if isinstance(value, Mapping) and value:
        items = []
        for key, item in value.items():
            words, unit = _unit_of(str(key))
            shown = readable_html(item) if _nested(item) else html.escape(readable_text(item, unit))
            items.append(f"<li>{html.escape(words)}: {shown}</li>")
        return f"<ul>{''.join(items)}</ul>"
    if isinstance(value, list | tuple) and _nested(value):
        return "<ol start='0'>" + "".join(f"<li>{readable_html(v)}</li>" for v in value) + "</ol>"
    return html.escape(readable_text(value))


def _pair(value: Any) -> tuple[Any, Any]:
    """``(lo, hi)`` of a stored ``[lo, hi]`` (``None`` for what is not there)."""
    items = list(value) if isinstance(value, list | tuple) else []
    return (items[0] if items else None, items[1] if len(items) > 1 else None)


def _ranges(values: Mapping, group: str, suffix: str) -> list[MetricRow]:
    ordered = [j for j in JOINTS if j in values] + [j for j in values if j not in JOINTS]
    return [
        MetricRow(group, f"{JOINTS.get(j, _words(j))} reached{suffix}",
                  span_text(*_pair(values[j]), "deg"))
        for j in ordered
    ]  # fmt: skip


def _peak_rms(values: Mapping, what: str, key: str, unit: str, group: str) -> MetricRow | None:
    peak, rms = values.get(f"{key}_peak_{unit}"), values.get(f"{key}_rms_{unit}")
    if peak is None and rms is None:
        return None
    name = {"n": "N", "nm": "N m"}[unit]
    return MetricRow(group, what, f"peak {_quantity(peak, name)}, RMS {_quantity(rms, name)}")


def _interaction(values: Mapping) -> list[MetricRow]:
    group = "Interaction with the platform"
    rows = [
        _peak_rms(values, "interaction force", "force", "n", group),
        _peak_rms(values, "interaction moment", "moment", "nm", group),
    ]
    return [r for r in rows if r is not None]


def _knee_load(values: Mapping) -> list[MetricRow]:
    group = "Knee load (estimated)"
    rows = [
        _peak_rms(values, "knee load, force", "force", "n", group),
        _peak_rms(values, "knee load, moment", "moment", "nm", group),
    ]
    if "flexion_moment_range_nm" in values:
        lo, hi = _pair(values["flexion_moment_range_nm"])
        rows.append(MetricRow(group, "knee flexion moment", span_text(lo, hi, "N m", 1)))
    band_ms = _fixed(1000.0 * values["band_s"], 0) if not _missing(values.get("band_s")) else ""
    for what in ("force", "moment"):
        if f"{what}_error_rms_relative" in values:
            text = f"RMS {_percent(values[f'{what}_error_rms_relative'])} of the truth's"
            banded = values.get(f"{what}_error_rms_relative_band")
            if banded is not None:
                text += f" ({_percent(banded)} in {band_ms} ms means)"
            rows.append(MetricRow(group, f"knee load estimate error, {what}", text))
    if "flexion_moment_error_rms_nm_band" in values:
        rows.append(MetricRow(
            group, "knee load estimate error, flexion moment",
            f"RMS {_quantity(values['flexion_moment_error_rms_nm_band'], 'N m', 2)} "
            f"in {band_ms} ms means",
        ))  # fmt: skip
    return [r for r in rows if r is not None]


def _effort_unit(direction: Any) -> str:
    """A target along a force is in N, one along a moment only in N m."""
    if isinstance(direction, list | tuple) and len(direction) == 6:
        if all(not _missing(v) and abs(v) < 1e-12 for v in direction[:3]):
            return "N m"
    return "N"


def _tracking(values: Mapping) -> list[MetricRow]:
    group = "Effort asked of the patient"
    unit = _effort_unit(values.get("direction"))
    rows = [
        MetricRow(group, "effort asked", _quantity(values.get("target"), unit)),
        MetricRow(group, "mean effort given", _quantity(values.get("mean_effort"), unit)),
    ]
    error = f"RMS {_quantity(values.get('error_rms'), unit)}"
    if values.get("samples") is not None:
        error += f" over {values['samples']} samples"
    rows.append(MetricRow(group, "effort error while asked", error))
    return rows


def _admittance(values: Mapping) -> list[MetricRow]:
    group = "Admittance (fitted from the recording)"
    rows = []
    for axis, fit in values.items():
        label = f"admittance along {axis}"
        if not isinstance(fit, Mapping):
            rows.append(MetricRow(group, label, readable_text(fit)))
        elif "error" in fit:
            why = str(fit["error"]).removeprefix("fit_admittance: ")
            rows.append(MetricRow(group, label, f"not fitted: {why}"))
        else:
            rows.append(MetricRow(group, label, (
                f"mass {_quantity(fit.get('mass'), 'kg', 0)} "
                f"(set {_quantity(fit.get('mass_configured'), 'kg', 0)}), "
                f"damping {_quantity(fit.get('damping'), 'N s/m', 0)} "
                f"(set {_quantity(fit.get('damping_configured'), 'N s/m', 0)})"
            )))  # fmt: skip
    return rows


def _events(codes: Any) -> str:
    if not codes:
        return "none"
    counts: dict[str, int] = {}
    for code in codes:
        counts[str(code)] = counts.get(str(code), 0) + 1
    return ", ".join(code if n == 1 else f"{code} ({n} times)" for code, n in counts.items())


def _generic(group: str, key: str, value: Any) -> list[MetricRow]:
    """A metric this module does not know: its words, its unit from the key's suffix."""
    if isinstance(value, Mapping):
        rows = []
        for inner, item in value.items():
            words, unit = _unit_of(str(inner))
            rows.append(MetricRow(group, f"{_words(key)}, {words}", readable_text(item, unit)))
        return rows
    words, unit = _unit_of(key)
    return [MetricRow(group, words, readable_text(value, unit))]


def metric_rows(metrics: Mapping[str, Any]) -> list[MetricRow]:
    """The rows of an exercise's metrics table (see the module doc), in the order shown."""
    rows: list[MetricRow] = []
    known = {
        "range_of_motion_deg": lambda v: _ranges(v, "Movement", ""),
        "interaction_force": _interaction,
        "force_tracking": _tracking,
        "knee_load": _knee_load,
        "admittance_fit": _admittance,
        "range_of_motion_true_deg": lambda v: _ranges(v, "The twin's truth (simulation only)",
                                                      " (truth)"),
    }  # fmt: skip
    for key, make in known.items():
        value = metrics.get(key)
        if isinstance(value, Mapping):
            rows.extend(make(value))
    others = "Other"
    if "reversals" in metrics:
        rows.append(MetricRow(others, "reversals on load", readable_text(metrics["reversals"])))
    if "safety_events" in metrics:
        rows.append(MetricRow(others, "safety events", _events(metrics["safety_events"])))
    for key, value in metrics.items():
        if key not in known and key not in ("reversals", "safety_events"):
            rows.extend(_generic(others, key, value))
    return rows
