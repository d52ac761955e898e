"""Offscreen pictures of the twin (MuJoCo's renderer with EGL or OSMesa).

MuJoCo chooses its OpenGL backend when it is first imported, from
``MUJOCO_GL``; :mod:`rehabpm.twin` sets ``egl`` unless the user chose
(``MUJOCO_GL=osmesa`` needs Debian's ``libosmesa6``). Nothing else in the twin
needs OpenGL: where no context can be made, :func:`gl_unavailable_reason`
says why and rendering raises :class:`RenderError` with that reason.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import mujoco
import numpy as np

from rehabpm.twin.twin import Twin

__all__ = ["CameraView", "RenderError", "gl_unavailable_reason", "render_rgb", "save_png"]


class RenderError(RuntimeError):
    """No OpenGL context could be made for offscreen rendering; the message says why."""


class CameraView:
    """A free camera looking at the robot: ``lookat_m`` in ``{f}``, distance, azimuth, elevation."""

    def __init__(
        self,
        *,
        lookat_m: tuple[float, float, float] = (0.0, 0.0, 0.38),
        distance_m: float = 2.1,
        azimuth_deg: float = 145.0,
        elevation_deg: float = -18.0,
    ) -> None:
        self.lookat_m = lookat_m
        self.distance_m = distance_m
        self.azimuth_deg = azimuth_deg
        self.elevation_deg = elevation_deg

    def to_mjv(self) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = self.lookat_m
        camera.distance = self.distance_m
        camera.azimuth = self.azimuth_deg
        camera.elevation = self.elevation_deg
        return camera


@cache
def gl_unavailable_reason() -> str | None:
    """``None`` if an offscreen OpenGL context can be made here, else the reason."""
    backend = os.environ.get("MUJOCO_GL", "")
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        renderer = mujoco.Renderer(model, 8, 8)
        renderer.close()
    except Exception as exc:
        return (
            f"no offscreen OpenGL context with MUJOCO_GL={backend!r}: {type(exc).__name__}: {exc}"
        )
    return None


def render_rgb(
    twin: Twin, *, width: int = 960, height: int = 720, camera: CameraView | None = None
) -> np.ndarray:
    """The twin as it is now, ``(height, width, 3)`` uint8 RGB.

    Raises:
        RenderError: no OpenGL context (the reason is in the message).
        ValueError: a size outside ``1 .. 1280 x 960`` (the model's offscreen buffer).
    """
    if not (1 <= width <= 1280 and 1 <= height <= 960):
        raise ValueError(f"render: size {width} x {height} outside 1..1280 x 1..960 pixels")
    reason = gl_unavailable_reason()
    if reason is not None:
        raise RenderError(reason)
    physics = twin._physics  # the twin package owns MuJoCo data
    mujoco.mj_forward(physics.model, physics.data)
    renderer = mujoco.Renderer(physics.model, height, width)
    try:
        renderer.update_scene(physics.data, camera=(camera or CameraView()).to_mjv())
        return renderer.render().copy()
    finally:
        renderer.close()


def save_png(rgb: np.ndarray, path: str | Path) -> Path:
    """Write an RGB image as PNG (matplotlib's writer, no display needed)."""
    from matplotlib import image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.imsave(path, rgb)
    return path
