"""Workspace figure: reachable set, conditioning and Type II singular surfaces.

Three slices of the pose space ``(x, z, pitch, yaw)`` (m, m, rad, rad) are drawn
with :func:`rehabpm.kinematics.workspace`:

(a) ``x``-``z`` at ``pitch = yaw = 0``;
(b) ``yaw``-``pitch`` at ``x = home x``, ``z = SLICE_Z_M``;
(c) ``x``-``pitch`` at ``yaw = 0``, ``z = SLICE_Z_M``.

Reachable poses (every stroke and joint-cone limit respected) are coloured by
``log10(cond J)``; unreachable poses are masked. The Type II singular surfaces
are where ``det J`` (``J = dq/dpose``) changes sign; they are drawn as the
``det J = 0`` contour, solid where reachable and dotted beyond. MECHANISM.md
("Singularities") says where they lie for the paper's geometry; the summary
locates them on two lines through ``(home x, SLICE_Z_M)`` by sampling finely.

matplotlib is imported here and nowhere in ``rehabpm.kinematics``; the figure
is rendered with the Agg canvas directly, so no display and no global pyplot
state are involved.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from rehabpm.geometry import Geometry
from rehabpm.kinematics import WorkspaceMap, singularity_indices, workspace

__all__ = ["WorkspaceSummary", "locate_sign_changes", "plot_workspace"]

X_RANGE_M = (-0.25, 0.25)
"""Range of ``x`` in panels (a) and (c), m."""
Z_RANGE_M = (0.55, 0.95)
"""Range of ``z`` in panel (a), m."""
ANGLE_RANGE_RAD = (-0.4, 0.4)
"""Range of pitch and yaw in panels (b) and (c), and of the singularity lines, rad."""
SLICE_Z_M = 0.68
"""Height of slices (b), (c) and of the singularity lines (MECHANISM.md), m."""
DEFAULT_RESOLUTION = 201
"""Samples per axis of each slice."""
LINE_SAMPLES = 2001
"""Samples of the 1-D lines on which the sign changes of ``det J`` are located."""

_SINGULAR_COLOUR = "#e6007e"
_UNREACHABLE_COLOUR = "#d9d9d9"
_LABEL_BOX = {"boxstyle": "round", "fc": "white", "alpha": 0.8, "lw": 0}


@dataclass(frozen=True)
class WorkspaceSummary:
    """The numbers the workspace figure shows.

    Attributes:
        robot: ``Geometry.name``.
        path: the PNG written.
        home_pose: ``(x, z, pitch, yaw)`` of the robot's home pose, m and rad.
        reachable_fraction_x_z: reachable share of slice (a), in [0, 1].
        reachable_fraction_yaw_pitch: reachable share of slice (b).
        reachable_fraction_x_pitch: reachable share of slice (c).
        line_x_m, line_z_m: the point ``(x, z)`` both singularity lines pass through, m.
        yaw_crossings_rad: yaw values where ``det J`` changes sign on the line
            ``(line_x_m, line_z_m, pitch = 0, yaw)``, between reachable samples, rad.
        pitch_crossings_rad: pitch values where ``det J`` changes sign on the line
            ``(line_x_m, line_z_m, pitch, yaw = 0)``, between reachable samples, rad.
    """

    robot: str
    path: Path
    home_pose: tuple[float, float, float, float]
    reachable_fraction_x_z: float
    reachable_fraction_yaw_pitch: float
    reachable_fraction_x_pitch: float
    line_x_m: float
    line_z_m: float
    yaw_crossings_rad: tuple[float, ...]
    pitch_crossings_rad: tuple[float, ...]

    def to_dict(self) -> dict[str, object]:
        """Plain JSON-ready values (the path as a string, tuples as lists)."""
        out = asdict(self)
        out["path"] = str(self.path)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def locate_sign_changes(values_1d: object, det_1d: object) -> list[float]:
    """Where a sampled function changes sign, by linear interpolation between samples.

    Args:
        values_1d: ``(n,)`` sample positions (e.g. yaw in rad), monotonic.
        det_1d: ``(n,)`` function values at those positions (e.g. ``det J``).
            NaN or infinite samples (e.g. unreachable poses) break the line: no
            crossing is reported across them.

    Returns:
        The crossing positions in the order of the samples. A sample that is
        exactly zero between samples of opposite sign is a crossing at that
        sample (the middle of a run of exact zeros); a zero touched without a
        change of sign is not.

    Raises:
        ValueError: the inputs are not 1-D arrays of the same length.
    """
    v = np.asarray(values_1d, dtype=float)
    d = np.asarray(det_1d, dtype=float)
    if v.ndim != 1 or v.shape != d.shape:
        raise ValueError(
            f"locate_sign_changes: expected two 1-D arrays of one length, "
            f"got shapes {v.shape} and {d.shape}"
        )
    found: list[tuple[float, float]] = []  # (sample index, position): sorted at the end
    finite = np.isfinite(d)
    a, b = d[:-1], d[1:]
    with np.errstate(invalid="ignore", over="ignore"):
        strict = np.flatnonzero((a * b < 0.0) & finite[:-1] & finite[1:])
    for i in strict:
        found.append((i + 0.5, float(v[i] + (v[i + 1] - v[i]) * d[i] / (d[i] - d[i + 1]))))
    zeros = np.flatnonzero(d == 0.0)
    if zeros.size:
        # Runs of consecutive exact zeros: a crossing when the finite neighbours differ in sign.
        breaks = np.flatnonzero(np.diff(zeros) > 1)
        for start, stop in zip(
            zeros[np.r_[0, breaks + 1]], zeros[np.r_[breaks, zeros.size - 1]], strict=True
        ):
            if start == 0 or stop == d.size - 1:
                continue
            before, after = d[start - 1], d[stop + 1]
            if finite[start - 1] and finite[stop + 1] and before * after < 0.0:
                found.append((0.5 * (start + stop), float(0.5 * (v[start] + v[stop]))))
    return [position for _, position in sorted(found)]


def _line_crossings(
    geometry: Geometry, *, x: float, z: float, pitch: object, yaw: object, axis: np.ndarray
) -> tuple[float, ...]:
    line = workspace(geometry, x=x, z=z, pitch=pitch, yaw=yaw)
    det = np.where(line.reachable, line.det, np.nan).ravel()
    return tuple(locate_sign_changes(axis, det))


@dataclass(frozen=True)
class _Panel:
    """A 2-D slice indexed ``(horizontal, vertical)``."""

    reachable: np.ndarray
    det: np.ndarray
    cond: np.ndarray

    @classmethod
    def of(cls, slice_map: WorkspaceMap, *, transpose: bool = False) -> _Panel:
        arrays = (slice_map.reachable, slice_map.det, slice_map.cond)
        arrays = tuple(a.squeeze() for a in arrays)
        if transpose:
            arrays = tuple(a.T for a in arrays)
        return cls(*arrays)


def _draw_slice(
    ax,
    *,
    h: np.ndarray,
    v: np.ndarray,
    panel: _Panel,
    norm: Normalize,
    title: str,
    xlabel: str,
    ylabel: str,
    home_hv: tuple[float, float],
):
    """One panel, ``h`` along the horizontal axis and ``v`` vertical.

    Returns:
        The colour mesh (for the colour bar) and the reachable share of the slice.
    """
    reachable, det = panel.reachable, panel.det
    with np.errstate(divide="ignore"):
        log_cond = np.log10(panel.cond)
    shown = np.ma.masked_where(~reachable | ~np.isfinite(log_cond), log_cond)
    ax.set_facecolor(_UNREACHABLE_COLOUR)
    # Arrays are indexed (h, v); pcolormesh wants (rows = v, columns = h).
    mesh = ax.pcolormesh(h, v, shown.T, cmap="viridis", norm=norm, shading="nearest")
    finite = det[np.isfinite(det)]
    if finite.size and finite.min() < 0.0 < finite.max():
        # The whole surface, faint, then its reachable part in the strong colour.
        ax.contour(
            h, v, det.T, levels=[0.0], colors=_SINGULAR_COLOUR, linewidths=1.0, linestyles=":"
        )
        inside = np.ma.masked_where(~reachable, det)
        if inside.count() and inside.min() < 0.0 < inside.max():
            ax.contour(h, v, inside.T, levels=[0.0], colors=_SINGULAR_COLOUR, linewidths=2.5)
    ax.plot(
        *home_hv,
        marker="*",
        markersize=16,
        color="white",
        markeredgecolor="black",
        linestyle="none",
    )
    fraction = float(np.mean(reachable))
    ax.set_title(f"{title}\nreachable: {100.0 * fraction:.1f} % of the slice", fontsize=10)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_xlim(h[0], h[-1])
    ax.set_ylim(v[0], v[-1])
    return mesh, fraction


def _mark_crossing(ax, hv: tuple[float, float], text: str, *, offset: tuple[int, int], **align):
    """A located sign change of ``det J``: a ring at ``hv`` and its value beside it."""
    ax.plot(*hv, "o", color="black", markerfacecolor="none", markersize=9)
    ax.annotate(
        text, hv, textcoords="offset points", xytext=offset, fontsize=9, bbox=_LABEL_BOX, **align
    )


def plot_workspace(
    geometry: Geometry, out_path: str | Path, *, resolution: int = DEFAULT_RESOLUTION
) -> WorkspaceSummary:
    """Draw the three workspace slices of ``geometry`` into a PNG at ``out_path``.

    Args:
        geometry: the robot.
        out_path: PNG file to write; its folder must exist.
        resolution: samples per axis of each slice (at least 11).

    Returns:
        The :class:`WorkspaceSummary` of the numbers shown.

    Raises:
        ValueError: ``resolution`` below 11.
        OSError: the file cannot be written.
    """
    if resolution < 11:
        raise ValueError(f"plot_workspace: resolution must be at least 11, got {resolution}")
    out_path = Path(out_path)
    home = tuple(float(v) for v in geometry.home_pose)
    x_home, z_home, pitch_home, yaw_home = home
    x = np.linspace(*X_RANGE_M, resolution)
    z = np.linspace(*Z_RANGE_M, resolution)
    angle = np.linspace(*ANGLE_RANGE_RAD, resolution)
    slice_xz = workspace(geometry, x=x, z=z, pitch=0.0, yaw=0.0)
    slice_yaw_pitch = workspace(geometry, x=x_home, z=SLICE_Z_M, pitch=angle, yaw=angle)
    slice_x_pitch = workspace(geometry, x=x, z=SLICE_Z_M, pitch=angle, yaw=0.0)

    line = np.linspace(*ANGLE_RANGE_RAD, LINE_SAMPLES)
    yaw_crossings = _line_crossings(geometry, x=x_home, z=SLICE_Z_M, pitch=0.0, yaw=line, axis=line)
    pitch_crossings = _line_crossings(
        geometry, x=x_home, z=SLICE_Z_M, pitch=line, yaw=0.0, axis=line
    )

    # One colour scale for the three panels; the tail towards the singular
    # surfaces (cond -> inf) is clipped so the interior keeps its contrast.
    log_conds = [
        np.log10(m.cond[m.reachable & np.isfinite(m.cond)])
        for m in (slice_xz, slice_yaw_pitch, slice_x_pitch)
    ]
    pooled = np.concatenate(log_conds)
    lo = float(pooled.min()) if pooled.size else 0.0
    hi = float(np.percentile(pooled, 98.0)) if pooled.size else 1.0
    norm = Normalize(vmin=math.floor(10.0 * lo) / 10.0, vmax=max(hi, lo + 1.0))

    fig = Figure(figsize=(17.0, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    home_det = float(singularity_indices(geometry, geometry.home_pose)[0])
    fig.suptitle(
        f"Workspace of the 3UPS+RPU robot '{geometry.name}': reachable poses coloured by "
        f"log10(cond J), Type II singularities (det J = 0); det J at home = {home_det:.3e}",
        fontsize=12,
    )
    mesh, fraction_xz = _draw_slice(
        axes[0],
        h=x,
        v=z,
        panel=_Panel.of(slice_xz),
        norm=norm,
        title=f"(a) {geometry.name}: x-z slice, pitch = yaw = 0",
        xlabel="x (m)",
        ylabel="z (m)",
        home_hv=(x_home, z_home),
    )
    axes[0].set_aspect("equal")
    _, fraction_yaw_pitch = _draw_slice(
        axes[1],
        h=angle,
        v=angle,
        # workspace() orders the grid (pitch, yaw); the panel puts yaw horizontally.
        panel=_Panel.of(slice_yaw_pitch, transpose=True),
        norm=norm,
        title=f"(b) {geometry.name}: yaw-pitch slice, x = {x_home:g} m, z = {SLICE_Z_M:g} m",
        xlabel="yaw ψ (rad)",
        ylabel="pitch θ (rad)",
        home_hv=(yaw_home, pitch_home),
    )
    axes[1].set_aspect("equal")
    # The two lines on which the sign changes are located, and what was found.
    axes[1].axhline(0.0, color="black", lw=0.6, ls="--", alpha=0.6)
    axes[1].axvline(0.0, color="black", lw=0.6, ls="--", alpha=0.6)
    if not yaw_crossings and not pitch_crossings:
        axes[1].text(
            0.5,
            0.03,
            "det J keeps its sign on both dashed lines",
            transform=axes[1].transAxes,
            ha="center",
            fontsize=9,
            bbox=_LABEL_BOX,
        )
    for yaw_c in yaw_crossings:
        _mark_crossing(axes[1], (yaw_c, 0.0), f"ψ = {yaw_c:+.3f}", offset=(0, 9), ha="center")
    for pitch_c in pitch_crossings:
        _mark_crossing(axes[1], (0.0, pitch_c), f"θ = {pitch_c:+.3f}", offset=(8, 0), va="center")
    _, fraction_x_pitch = _draw_slice(
        axes[2],
        h=x,
        v=angle,
        panel=_Panel.of(slice_x_pitch),
        norm=norm,
        title=f"(c) {geometry.name}: x-pitch slice, yaw = 0, z = {SLICE_Z_M:g} m",
        xlabel="x (m)",
        ylabel="pitch θ (rad)",
        home_hv=(x_home, pitch_home),
    )
    colourbar = fig.colorbar(
        mesh, ax=list(axes), location="bottom", shrink=0.5, extend="max", pad=0.02, aspect=50
    )
    colourbar.set_label("log10(cond J), J = dq/dpose (reachable poses only)")
    fig.legend(
        handles=[
            Line2D([], [], color=_SINGULAR_COLOUR, lw=2.5, label="det J = 0, reachable"),
            Line2D([], [], color=_SINGULAR_COLOUR, lw=1.0, ls=":", label="det J = 0, unreachable"),
            Patch(color=_UNREACHABLE_COLOUR, label="unreachable (joint limits)"),
            Line2D(
                [], [], marker="*", ms=14, color="white", mec="black", ls="none", label="home pose"
            ),
            Line2D(
                [],
                [],
                marker="o",
                ms=9,
                color="black",
                mfc="none",
                ls="none",
                label="located sign change of det J",
            ),
        ],
        loc="outside lower center",
        ncols=5,
        fontsize=9,
        frameon=False,
    )
    fig.savefig(out_path, dpi=110)
    return WorkspaceSummary(
        robot=geometry.name,
        path=out_path,
        home_pose=home,
        reachable_fraction_x_z=fraction_xz,
        reachable_fraction_yaw_pitch=fraction_yaw_pitch,
        reachable_fraction_x_pitch=fraction_x_pitch,
        line_x_m=x_home,
        line_z_m=SLICE_Z_M,
        yaw_crossings_rad=yaw_crossings,
        pitch_crossings_rad=pitch_crossings,
    )
