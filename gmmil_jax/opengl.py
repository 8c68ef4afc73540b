"""Headless OpenGL for MuJoCo's renderer, chosen before MuJoCo is imported.

MuJoCo chooses its OpenGL platform when it is first imported, from ``MUJOCO_GL``. When
that is unset, there is no X display and MuJoCo is not imported yet, importing this
module sets ``MUJOCO_GL=egl`` if libEGL is installed, else ``osmesa`` if libOSMesa is; an
explicit ``MUJOCO_GL`` is always honoured. ``gl_problem()`` says why ``import mujoco``
would fail with the platform set, so that a command can print one line instead.
This module imports neither MuJoCo nor JAX.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

__all__ = ["choose_headless_gl", "gl_problem"]


def choose_headless_gl() -> None:
    """Set ``MUJOCO_GL`` to a headless platform where the user left it to us (see above)."""
    if "mujoco" in sys.modules or os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY"):
        return
    platform = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    if platform in ("egl", "osmesa"):
        os.environ["MUJOCO_GL"] = platform
    elif ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"
    elif ctypes.util.find_library("OSMesa"):
        os.environ["MUJOCO_GL"] = "osmesa"


def gl_problem() -> str | None:
    """Why ``import mujoco`` would fail with the ``MUJOCO_GL`` set here, else None.

    MuJoCo imports its OpenGL platform at import time, and a missing libOSMesa then fails
    with a bare ``AttributeError`` deep in PyOpenGL."""
    gl = os.environ.get("MUJOCO_GL", "").lower().strip()
    known = ("", "egl", "osmesa", "glfw", "glx", "disable", "disabled", "off", "false", "0")
    if gl not in known + ("enable", "enabled", "on", "true", "1"):
        return f"MUJOCO_GL={gl} is not a MuJoCo OpenGL platform; use egl, osmesa or glfw"
    if gl == "osmesa" and not ctypes.util.find_library("OSMesa"):
        return (
            "MUJOCO_GL=osmesa but libOSMesa is not installed: `apt install libosmesa6`, "
            "or use MUJOCO_GL=egl"
        )
    if gl == "egl" and not ctypes.util.find_library("EGL"):
        return (
            "MUJOCO_GL=egl but libEGL is not installed: `apt install libegl1` (with a GPU "
            "driver or libgl1-mesa-dri), or use MUJOCO_GL=osmesa"
        )
    return None


choose_headless_gl()
