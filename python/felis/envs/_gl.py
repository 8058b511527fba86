"""Choose MuJoCo's OpenGL backend for headless machines before MuJoCo is imported.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so the choice has to be made
before that import. On a Linux machine without a display we prefer EGL (hardware or Mesa's
llvmpipe) and fall back to OSMesa where no EGL library is installed. A value set by the user always
wins, and nothing is changed once ``mujoco`` has been imported.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

_HEADLESS_BACKENDS = (("egl", "EGL"), ("osmesa", "OSMesa"))


def configure_headless_gl() -> str | None:
    """Set ``MUJOCO_GL`` to ``egl`` or ``osmesa`` on a headless Linux machine if it is unset.

    Returns:
        The backend now in ``MUJOCO_GL`` (possibly the user's own), or ``None`` when the default
        (GLFW, which needs a display) applies.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen is not None:
        return chosen
    if not sys.platform.startswith("linux") or "mujoco" in sys.modules:
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    platform = os.environ.get("PYOPENGL_PLATFORM")
    for backend, library in _HEADLESS_BACKENDS:
        # MuJoCo's EGL/OSMesa contexts refuse a conflicting PyOpenGL platform.
        if platform and platform.lower() != backend:
            continue
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def gl_unavailable_reason() -> str | None:
    """Why MuJoCo's OpenGL renderer cannot work here, or ``None`` if it may.

    A cheap check (no context is created): it spots a missing display or library, not a broken
    driver.
    """
    backend = (os.environ.get("MUJOCO_GL") or "").lower()
    if backend in ("disable", "disabled", "off", "false", "0"):
        return f"MUJOCO_GL={backend!r} disables OpenGL"
    if backend == "egl":
        return None if ctypes.util.find_library("EGL") else "MUJOCO_GL=egl but no libEGL found"
    if backend == "osmesa":
        if ctypes.util.find_library("OSMesa"):
            return None
        return "MUJOCO_GL=osmesa but no libOSMesa found"
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        found = [b for b, library in _HEADLESS_BACKENDS if ctypes.util.find_library(library)]
        if found:  # MUJOCO_GL names a backend that needs a display (glfw) or none MuJoCo knows
            return f"no display for MUJOCO_GL={backend or 'glfw'!r}; set MUJOCO_GL={found[0]}"
        return "no display and neither libEGL nor libOSMesa found (set MUJOCO_GL=egl or osmesa)"
    return None
