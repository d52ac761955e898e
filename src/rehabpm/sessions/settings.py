"""The deployment's settings, stored in the database; only an engineer changes them.

=================================================  =========  ==============================
key                                                default    what
=================================================  =========  ==============================
``robot``                                          ``None``   the robot's bundled name (None:
                                                              each program's own robot)
``seed``                                           ``0``      the twin's noise seed
``realtime``                                       ``False``  run the loop on the wall clock
``deployment.patient_safety.force_limit_scale``    ``1.0``    scales the mode's force and
                                                              moment limits, in (0, 1]
=================================================  =========  ==============================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sqlalchemy import select

from rehabpm.geometry import GeometryFileError, robot_file
from rehabpm.sessions.accounts import ENGINEER, require_role
from rehabpm.sessions.audit import record
from rehabpm.sessions.db import Database, SessionsError
from rehabpm.sessions.models import Setting, utc_now

__all__ = ["SETTING_DEFAULTS", "get_setting", "get_settings", "set_setting"]


def _robot(value: Any) -> Any:
    if value is None:
        return None
    if not isinstance(value, str):
        raise ValueError(f"expected a bundled robot's name, got {value!r}")
    try:
        robot_file(value)
    except GeometryFileError:
        raise ValueError(f"no bundled robot {value!r}") from None
    return value


def _seed(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**32:
        raise ValueError(f"expected an integer in [0, 2**32), got {value!r}")
    return value


def _flag(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"expected true or false, got {value!r}")
    return value


def _scale(value: Any) -> float:
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not math.isfinite(value) or not 0.0 < value <= 1.0:
        raise ValueError(f"expected a number in (0, 1], got {value!r}")
    return float(value)


_VALIDATORS: dict[str, Callable[[Any], Any]] = {
    "robot": _robot,
    "seed": _seed,
    "realtime": _flag,
    "deployment.patient_safety.force_limit_scale": _scale,
}
SETTING_DEFAULTS: dict[str, Any] = {
    "robot": None,
    "seed": 0,
    "realtime": False,
    "deployment.patient_safety.force_limit_scale": 1.0,
}
"""Every setting's key and its value when none is stored."""


def _known(key: str) -> None:
    if key not in _VALIDATORS:
        raise SessionsError(f"setting: no setting {key!r} (known: {', '.join(_VALIDATORS)})")


def get_setting(db: Database, key: str) -> Any:
    """The stored value of ``key``, or its default (:data:`SETTING_DEFAULTS`).

    Raises:
        SessionsError: an unknown key.
    """
    _known(key)
    with db.session() as session:
        row = session.get(Setting, key)
    return SETTING_DEFAULTS[key] if row is None else row.value


def get_settings(db: Database) -> dict[str, Any]:
    """Every setting's value (stored or default)."""
    with db.session() as session:
        stored = {row.key: row.value for row in session.scalars(select(Setting))}
    return {key: stored.get(key, default) for key, default in SETTING_DEFAULTS.items()}


def set_setting(db: Database, key: str, value: Any, *, by: str, remote: str | None = None) -> Any:
    """Set ``key`` to ``value`` (validated) as the engineer ``by``; returns the value stored.

    Raises:
        SessionsError: an unknown key, a value the key does not take, or ``by`` is not an
            active engineer's account.
    """
    _known(key)
    require_role(db, by, ENGINEER)
    try:
        value = _VALIDATORS[key](value)
    except ValueError as exc:
        raise SessionsError(f"{key}: {exc}") from None
    with db.session() as session:
        row = session.get(Setting, key)
        before = SETTING_DEFAULTS[key] if row is None else row.value
        if row is None:
            session.add(Setting(key=key, value=value, updated_at=utc_now(), updated_by=by))
        else:
            row.value, row.updated_at, row.updated_by = value, utc_now(), by
        record(session, by, "setting.change", key, {"from": before, "to": value}, remote)
    return value
