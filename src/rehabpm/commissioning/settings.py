"""The bring-up's settings: a deployment's optional ``[commissioning]`` table.

::

    [commissioning]
    period_s = 0.005              # the motion loop's period (200 Hz)

    [commissioning.motion]        # every motion of the bring-up: one axis, the others braked
    max_force_n = 40.0            # the most force beyond gravity and friction, N
    bandwidth_rad_s = 10.0        # the position loop's bandwidth
    following_error_m = 0.001     # an axis this far behind is blocked: stop
    braked_motion_m = 0.0001      # a braked axis moving this far: its brake slips: stop
    excess_force_n = 30.0         # the force sensor's change that stops at once, N

    [commissioning.homing]
    mode = "axis"                 # one axis at a time, or "lift": all together, upwards
    direction = [-1, -1, -1, -1]  # ("axis") towards which end each axis looks
    speed_m_s = 0.005

    [commissioning.steps]
    max_move_m = 0.005            # the most a guided move may go
    speed_m_s = 0.002
    brake_test_fraction = 0.5     # of each brake's rated holding force
    brake_test_s = 0.3            # in each direction

Every value has a default chosen for the first day with the robot (low speed,
low force); none is a paper value. Unknown keys and values out of range are
refused, naming the field.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = [
    "CommissioningSettings",
    "HomingSettings",
    "MotionSettings",
    "StepSettings",
    "commissioning_settings",
]


def _positive(le: float) -> object:
    return Annotated[float, Field(gt=0.0, le=le, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MotionSettings(_Strict):
    """How every motion of the bring-up moves one axis (the others braked)."""

    max_force_n: _positive(200.0) = 40.0
    """The most force the position loop adds to the gravity and friction feed-forward, N
    (well below a brake's holding force, so the braked axes hold)."""
    bandwidth_rad_s: _positive(50.0) = 10.0
    """The position loop's stiffness as a bandwidth over the drive's back-EMF damping."""
    following_error_m: _positive(0.01) = 0.001
    """An axis this far behind its reference is blocked (or pushed): the motion stops."""
    braked_motion_m: _positive(0.001) = 1e-4
    """A braked axis moving this far means its brake slips: the motion stops."""
    excess_force_n: _positive(500.0) = 30.0
    """A change of the force sensor's force this large since the start stops at once, N."""


class HomingSettings(_Strict):
    """Homing by index pulse (``commissioning.homing``)."""

    mode: Literal["axis", "lift"] = "axis"
    """``axis``: one axis at a time, the others braked; ``lift``: every axis together
    along the joint path that lifts the platform straight up (for a robot whose one-axis
    paths are ill-conditioned at its park pose, such as the paper's)."""
    direction: Annotated[list[Literal[-1, 1]], Field(min_length=4, max_length=4)] = [
        -1, -1, -1, -1,
    ]  # fmt: skip
    """Per axis, towards which end of its stroke it looks for the index pulse."""
    speed_m_s: _positive(0.02) = 0.005
    order: Annotated[list[Annotated[int, Field(ge=0, le=3)]], Field(min_length=1,
                                                                     max_length=4)] = [
        0, 1, 2, 3,
    ]  # fmt: skip
    """The axes homed, one at a time, in this order."""


class StepSettings(_Strict):
    """The guided steps (``rehabpm hardware step``)."""

    max_move_m: _positive(0.02) = 0.005
    speed_m_s: _positive(0.01) = 0.002
    brake_test_fraction: _positive(0.9) = 0.5
    """The test force on each brake, as a fraction of its rated holding force."""
    brake_test_s: _positive(5.0) = 0.3


class CommissioningSettings(_Strict):
    """A deployment's ``[commissioning]`` table."""

    period_s: _positive(0.01) = 0.005
    motion: MotionSettings = MotionSettings()
    homing: HomingSettings = HomingSettings()
    steps: StepSettings = StepSettings()


def commissioning_settings(raw: object, where: str = "deployment") -> CommissioningSettings:
    """The ``[commissioning]`` table ``raw`` validated (``None``: the defaults).

    Raises:
        ValueError: not a table, an unknown key or a value out of range, naming
            ``where`` and the field.
    """
    if raw is None:
        return CommissioningSettings()
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: [commissioning] must be a table, got {raw!r}")
    try:
        settings = CommissioningSettings.model_validate(dict(raw))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()
        )
        raise ValueError(f"{where}: [commissioning]: {problems}") from None
    if len(set(settings.homing.order)) != len(settings.homing.order):
        raise ValueError(
            f"{where}: [commissioning] homing.order: {settings.homing.order} names an axis twice"
        )
    return settings
