"""MuJoCo's renderer: cameras, an OpenGL context with a clear error, frames of ``qpos``
configurations, and writing them (MP4 with imageio-ffmpeg, else numbered PNGs).

Importing it picks a headless OpenGL platform first (``gmmil_jax.opengl``) where MuJoCo
is not imported yet. Where MuJoCo was imported first, with GLFW and no display,
``open_renderer`` says what to set.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

from gmmil_jax import opengl  # noqa: F401  (picks a headless OpenGL: before MuJoCo's import)

# isort: split
import mujoco
import numpy as np

__all__ = [
    "CAMERAS",
    "RenderError",
    "frames_from_qpos",
    "gl_platform",
    "make_camera",
    "mp4_writer_available",
    "open_renderer",
    "write_frames",
]

CAMERAS: dict[str, dict[str, Any]] = {
    "hopper": dict(distance=3.0, elevation=-15.0, azimuth=90.0, track=True),
    "walker2d": dict(distance=4.0, elevation=-15.0, azimuth=90.0, track=True),
    "halfcheetah": dict(distance=4.5, elevation=-15.0, azimuth=90.0, track=True),
    "ant": dict(distance=6.0, elevation=-30.0, azimuth=90.0, track=True),
    "humanoid": dict(distance=4.0, elevation=-15.0, azimuth=90.0, track=True),
    "reacher": dict(distance=0.9, elevation=-90.0, azimuth=90.0, track=False),
}
"""Camera per task (metres, degrees): the walkers are tracked (their root body) from the
side, reacher is seen from above. Other models get ``mjv_defaultFreeCamera``."""


class RenderError(RuntimeError):
    """The run cannot be rendered (task without a MuJoCo model, no OpenGL, bad output)."""


def make_camera(model: mujoco.MjModel, task_name: str) -> mujoco.MjvCamera:
    """The camera of ``CAMERAS`` for ``task_name``; MuJoCo's default free camera otherwise."""
    camera = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, camera)
    view = CAMERAS.get(task_name.removeprefix("brax:"))
    if view is None:
        return camera
    if view["track"] and model.nbody > 1:
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = 1
    camera.distance = view["distance"]
    camera.elevation = view["elevation"]
    camera.azimuth = view["azimuth"]
    return camera


def gl_platform() -> str | None:
    """The OpenGL platform MuJoCo loaded in this process (``"egl"``, ``"osmesa"``,
    ``"glfw"``, …), None when its OpenGL is disabled or failed to load."""
    context = getattr(mujoco, "GLContext", None)
    return None if context is None else context.__module__.rsplit(".", 1)[-1]


def _gl_hint(platform: str | None) -> str:
    """What to install or set when ``platform`` cannot give an OpenGL context."""
    if platform == "egl":
        return (
            "EGL found no usable device; install an EGL driver (NVIDIA's, or "
            "`apt install libegl1 libgl1-mesa-dri`) or use MUJOCO_GL=osmesa with "
            "`apt install libosmesa6`"
        )
    if platform == "osmesa":
        return "OSMesa could not create a context; `apt install libosmesa6`, or use MUJOCO_GL=egl"
    return (
        f"no OpenGL context (MuJoCo's platform: {platform or 'none'}, MUJOCO_GL="
        f"{os.environ.get('MUJOCO_GL') or 'unset'}, no display); for headless rendering "
        "set MUJOCO_GL=egl (with libEGL) or MUJOCO_GL=osmesa (`apt install libosmesa6`) "
        "before MuJoCo is imported"
    )


def open_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    """``mujoco.Renderer`` of ``width × height``, or ``RenderError`` saying what to install."""
    if width <= 0 or height <= 0:
        raise RenderError(f"--width and --height must be positive, got {width}×{height}")
    platform = gl_platform()
    if platform in (None, "glfw") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        # Not even tried: GLFW without a display can abort the whole process.
        raise RenderError(f"cannot render: {_gl_hint(platform)}")
    off_w, off_h = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
    if width > off_w or height > off_h:
        # The offscreen buffer is the model's; enlarging it is harmless for rendering.
        model.vis.global_.offwidth = max(off_w, width)
        model.vis.global_.offheight = max(off_h, height)
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # EGL/OSMesa/GLFW raise assorted types
        detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
        raise RenderError(
            f"cannot render: {_gl_hint(platform)} ({type(err).__name__}: {detail})"
        ) from None


def frames_from_qpos(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    width: int,
    height: int,
    camera: mujoco.MjvCamera | None = None,
) -> np.ndarray:
    """Draw every configuration of ``qpos [T, nq]``: ``uint8 [T, height, width, 3]``.

    Each frame is ``mj_forward`` at ``qpos[t]`` (zero velocity: the picture depends on
    positions only) and one ``mujoco.Renderer`` pass from ``camera``.
    """
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"expected qpos [T, {model.nq}], got {qpos.shape}")
    data = mujoco.MjData(model)
    renderer = open_renderer(model, width, height)
    frames = np.empty((qpos.shape[0], height, width, 3), np.uint8)
    try:
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera if camera is not None else -1)
            frames[t] = renderer.render()
    finally:
        renderer.close()  # explicitly: EGL contexts freed at interpreter exit raise
    return frames


def _imageio():
    try:
        import imageio.v3 as iio

        return iio
    except ImportError:
        return None


def mp4_writer_available() -> bool:
    """Whether imageio can write MP4 here (it needs the imageio-ffmpeg package)."""
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return _imageio() is not None


def write_frames(frames: np.ndarray, out: Path, fps: float) -> Path:
    """Write ``frames [T, H, W, 3]`` to ``out``: an MP4 if it ends in ``.mp4`` and a writer
    exists, else numbered PNGs ``frame_00000.png …`` in the folder ``out`` (or
    ``<out without .mp4>_frames/``), replacing the frames an earlier render left there.
    Returns what was written."""
    out = Path(out)
    iio = _imageio()
    if out.suffix.lower() == ".mp4" and mp4_writer_available():
        if not out.parent.is_dir():
            raise RenderError(f"cannot write {out}: folder {out.parent} does not exist")
        try:
            with warnings.catch_warnings():
                # imageio-ffmpeg starts ffmpeg with a fork; harmless here (no JAX work runs).
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                iio.imwrite(out, frames, fps=fps, codec="libx264", macro_block_size=1)
        except OSError as err:
            raise RenderError(f"cannot write {out}: {err.strerror or err}") from None
        return out
    folder = out.with_name(out.stem + "_frames") if out.suffix.lower() == ".mp4" else out
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("frame_[0-9][0-9][0-9][0-9][0-9].png"):
            stale.unlink()  # frames of an earlier, longer render would stay mixed in
        for t, frame in enumerate(frames):
            path = folder / f"frame_{t:05d}.png"
            if iio is not None:
                iio.imwrite(path, frame)
            else:
                from PIL import Image

                Image.fromarray(frame).save(path)
    except OSError as err:
        raise RenderError(f"cannot write frames to {folder}: {err.strerror or err}") from None
    return folder
