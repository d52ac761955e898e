"""An exercise's metrics, from its recording (``metrics.json``).

- ``range_of_motion_deg``: each leg joint's smallest and largest angle, from
  ``/patient/joint_states`` (the leg model on the measured pose) and, in the
  twin, the truth (``/twin/patient/joint_states``).
- ``interaction_force``: peak and RMS of the force's norm (N) and of the
  moment's norm (N m) in ``/wrench`` (what the admittance integrates).
- ``knee_load``: peak and RMS of the estimated knee load's force and moment
  (``/patient/knee_load``); with the truth, the estimate's RMS error relative
  to the truth's RMS, for the force and the moment, sample by sample and in
  the band of a movement (:data:`MOVEMENT_BAND_S` means: the twin's controller
  shakes the platform at the loop's rate, which the truth at the knee carries
  and a 200 Hz sensor cannot).
- ``force_tracking``: during the windows the effort is asked, the RMS of the
  effort along the target direction minus the target level (N or N m).
- ``admittance_fit`` (modes with an admittance): ``M`` and ``D`` on x and z fitted by
  least squares to ``F = M a + D v`` (K = 0) or ``F - K e = M a + D v``, from
  ``/wrench`` and ``/pose_reference`` (central differences); given the admittance's box
  (``pose_min``, ``pose_max``) and ``braking_distance``, only where the reference is
  farther than the braking distance from every bound of the axes that move (the
  braking zones, where the admittance slows the pose towards a bound, are not its law).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from rehabpm.exercises.modes import Mode
from rehabpm.patient import LEG_JOINT_NAMES

__all__ = [
    "MOVEMENT_BAND_S",
    "band_means",
    "exercise_metrics",
    "fit_admittance",
    "outside_braking_zones",
]

MOVEMENT_BAND_S = 0.05
"""Means over 50 ms (a 20 Hz band): above the band of voluntary movement (below 10 Hz),
below the force sensor's 200 Hz."""


def band_means(time_s: np.ndarray, values: np.ndarray, width_s: float = MOVEMENT_BAND_S):
    """Means of ``values`` ``(n, k)`` over consecutive windows of ``width_s``."""
    step = float(np.median(np.diff(time_s))) if time_s.size > 1 else width_s
    n = max(1, round(width_s / step))
    m = values.shape[0] // n * n
    return values[:m].reshape(-1, n, values.shape[1]).mean(axis=1)


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else math.nan


def _vrms(values: np.ndarray) -> float:
    """RMS of the vectors' norms."""
    return float(np.sqrt(np.mean(np.sum(np.square(values), axis=1)))) if values.size else math.nan


def _range(angles: np.ndarray) -> dict:
    return {
        joint: [math.degrees(float(angles[:, k].min())), math.degrees(float(angles[:, k].max()))]
        for k, joint in enumerate(LEG_JOINT_NAMES)
    }


def fit_admittance(
    time_s: np.ndarray,
    force: np.ndarray,
    position: np.ndarray,
    stiffness: float = 0.0,
    origin: float | np.ndarray = 0.0,
    *,
    mask: np.ndarray | None = None,
) -> tuple[float, float]:
    """``(M, D)`` fitted to ``F - K (x - origin) = M a + D v`` on one axis (central differences).

    ``mask`` ``(n,)`` bool: fit only the samples where it and both neighbours are true
    (the differences span them).

    Raises:
        ValueError: fewer than 10 samples, or a motion too small to fit.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(position, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.size < 10:
        raise ValueError(f"fit_admittance: {t.size} samples, need at least 10")
    dt = np.diff(t)
    v = (x[2:] - x[:-2]) / (t[2:] - t[:-2])
    a = ((x[2:] - x[1:-1]) / dt[1:] - (x[1:-1] - x[:-2]) / dt[:-1]) / (0.5 * (t[2:] - t[:-2]))
    rhs = f[1:-1] - stiffness * (x[1:-1] - (origin if np.ndim(origin) == 0 else origin[1:-1]))
    A = np.stack([a, v], axis=1)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        rows = m[1:-1] & m[:-2] & m[2:]
        if rows.sum() < 10:
            raise ValueError(f"fit_admittance: {int(rows.sum())} samples in the mask, need 10")
        A, rhs = A[rows], rhs[rows]
    if np.linalg.matrix_rank(A) < 2 or float(np.ptp(x)) < 1e-6:
        raise ValueError("fit_admittance: the motion is too small to fit mass and damping")
    (m, d), *_ = np.linalg.lstsq(A, rhs, rcond=None)
    return float(m), float(d)


def outside_braking_zones(pose: np.ndarray, pose_min, pose_max, braking_distance) -> np.ndarray:
    """``(n,)`` bool: the poses ``(n, 4)`` farther than ``braking_distance`` (per axis) from
    every bound of the box's axes that move (an axis whose bounds are equal is held)."""
    pose = np.asarray(pose, dtype=float)
    lo, hi = np.asarray(pose_min, dtype=float), np.asarray(pose_max, dtype=float)
    d = np.asarray(braking_distance, dtype=float)
    moving = hi > lo
    far = (pose - lo > d) & (hi - pose > d)
    return np.all(far[:, moving], axis=1)


def exercise_metrics(
    arrays: Mapping,
    *,
    target: np.ndarray | None,
    windows_s: np.ndarray,
    admittance: Mapping | None = None,
    start_s: float = 0.0,
) -> dict:
    """The metrics of a recording read by :func:`rehabpm.recording.reader.read_arrays`.

    ``target``: the effort asked (``(6,)`` wrench, ``{f}``); ``windows_s``: ``(k, 2)`` times
    from the start of the run when it is asked; ``admittance``: the admittance's
    properties (``mode``, ``mass``, ``damping``, ``stiffness``).
    """
    out: dict = {}
    legs = arrays.get("/patient/joint_states")
    if legs is not None:
        out["range_of_motion_deg"] = _range(legs.fields["position"])
    truth = arrays.get("/twin/patient/joint_states")
    if truth is not None:
        out["range_of_motion_true_deg"] = _range(truth.fields["position"])
    wrench = arrays["/wrench"]
    t = (wrench.stamp_ns - wrench.stamp_ns[0]) * 1e-9 + start_s
    F, M = wrench.fields["force"], wrench.fields["torque"]
    f_norm, m_norm = np.linalg.norm(F, axis=1), np.linalg.norm(M, axis=1)
    out["interaction_force"] = {
        "force_peak_n": float(f_norm.max()), "force_rms_n": _rms(f_norm),
        "moment_peak_nm": float(m_norm.max()), "moment_rms_nm": _rms(m_norm),
    }  # fmt: skip
    knee = arrays.get("/patient/knee_load")
    if knee is not None:
        kf, km = knee.fields["force"], knee.fields["torque"]
        out["knee_load"] = {
            "force_peak_n": float(np.linalg.norm(kf, axis=1).max()),
            "force_rms_n": _rms(np.linalg.norm(kf, axis=1)),
            "moment_peak_nm": float(np.linalg.norm(km, axis=1).max()),
            "moment_rms_nm": _rms(np.linalg.norm(km, axis=1)),
            "flexion_moment_range_nm": [float(km[:, 1].min()), float(km[:, 1].max())],
        }
        true = arrays.get("/twin/patient/knee_load")
        if true is not None and true.stamp_ns.size == knee.stamp_ns.size:
            tf, tm = true.fields["force"], true.fields["torque"]
            out["knee_load"]["force_error_rms_relative"] = _vrms(kf - tf) / _vrms(tf)
            out["knee_load"]["moment_error_rms_relative"] = _vrms(km - tm) / _vrms(tm)
            tk = (knee.stamp_ns - knee.stamp_ns[0]) * 1e-9
            bf, btf = band_means(tk, kf), band_means(tk, tf)
            bm, btm = band_means(tk, km), band_means(tk, tm)
            out["knee_load"]["band_s"] = MOVEMENT_BAND_S
            out["knee_load"]["force_error_rms_relative_band"] = _vrms(bf - btf) / _vrms(btf)
            out["knee_load"]["moment_error_rms_relative_band"] = _vrms(bm - btm) / _vrms(btm)
            out["knee_load"]["flexion_moment_error_rms_nm_band"] = _rms(bm[:, 1] - btm[:, 1])
    if target is not None and len(windows_s):
        level = float(np.linalg.norm(target))
        direction = np.asarray(target) / level
        effort = np.concatenate([F, M], axis=1) @ direction
        inside = np.zeros(t.size, dtype=bool)
        for lo, hi in windows_s:
            inside |= (t >= lo) & (t <= hi)
        out["force_tracking"] = {
            "target": level, "direction": direction.tolist(),
            "error_rms": _rms(effort[inside] - level),
            "mean_effort": float(effort[inside].mean()) if inside.any() else math.nan,
            "samples": int(inside.sum()),
        }  # fmt: skip
    if admittance is not None and admittance.get("mode") not in (Mode.PASSIVE, Mode.ISOMETRIC):
        pose = arrays["/pose_reference"]
        if pose.stamp_ns.size == wrench.stamp_ns.size:
            fits = {}
            position = pose.fields["position"]
            mask = None
            if all(admittance.get(k) is not None for k in
                   ("pose_min", "pose_max", "braking_distance")):  # fmt: skip
                # /pose_reference's position is (x, 0, z); the box is (x, z, pitch, yaw).
                xz = position[:, [0, 2]]
                mask = outside_braking_zones(
                    xz, admittance["pose_min"][:2], admittance["pose_max"][:2],
                    admittance["braking_distance"][:2],
                )  # fmt: skip
            for axis, (column, force_column) in {"x": (0, 0), "z": (2, 2)}.items():
                k = 0 if axis == "x" else 1
                try:
                    m, d = fit_admittance(
                        t,
                        F[:, force_column],
                        position[:, column],
                        stiffness=float(admittance["stiffness"][k]),
                        origin=float(position[0, column]),
                        mask=mask,
                    )
                except ValueError as exc:
                    fits[axis] = {"error": str(exc)}
                    continue
                fits[axis] = {
                    "mass": m, "damping": d,
                    "damping_configured": float(admittance["damping"][k]),
                    "mass_configured": float(admittance["mass"][k]),
                    "samples": int(t.size if mask is None else mask.sum()),
                    "outside_braking_zones": mask is not None,
                }  # fmt: skip
            out["admittance_fit"] = fits
    return out
