"""Headless offscreen rendering: pick a MuJoCo GL backend and render fixed-camera frames.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so
:func:`select_gl_backend` must run before that import; ``ohil.sim`` calls it first thing.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import weakref

# Backend name -> (shared libraries it loads, Debian packages that provide them).
_BACKENDS: dict[str, tuple[tuple[str, ...], str]] = {
    "egl": (("libEGL.so.1",), "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"),
    "osmesa": (("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "libosmesa6"),
}


class RenderingUnavailableError(RuntimeError):
    """No offscreen OpenGL backend can be loaded on this machine."""


def _loadable(libraries: tuple[str, ...]) -> bool:
    for name in libraries:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def select_gl_backend() -> str:
    """Choose ``MUJOCO_GL`` (EGL through Mesa, else OSMesa) unless the user already set it.

    Returns:
        The backend in force.

    Raises:
        RenderingUnavailableError: neither backend's libraries load; the message names the
            Debian packages to install.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    for name, (libraries, _) in _BACKENDS.items():
        if _loadable(libraries):
            os.environ["MUJOCO_GL"] = name
            # PyOpenGL must agree with MuJoCo on the platform.
            os.environ.setdefault("PYOPENGL_PLATFORM", name)
            return name
    packages = " or ".join(f"`apt-get install {pkgs}`" for _, pkgs in _BACKENDS.values())
    raise RenderingUnavailableError(
        f"no offscreen OpenGL backend found (tried EGL and OSMesa): install {packages}, "
        "or set MUJOCO_GL to a backend that works here"
    )


_LIVE_RENDERERS: weakref.WeakSet = weakref.WeakSet()
_HOOKED = False


def _close_renderers() -> None:
    # Free GL contexts before the EGL display goes away at exit (else EGLError noise).
    for r in list(_LIVE_RENDERERS):
        r.close()


def make_renderer(model, height: int, width: int):
    """A ``mujoco.Renderer`` of the given size, with a clear error if GL cannot start."""
    import mujoco

    global _HOOKED
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
        if not _HOOKED:
            # Registered after the first context made MuJoCo register its display's exit
            # hook, so this one runs first (atexit is last in, first out).
            atexit.register(_close_renderers)
            _HOOKED = True
        _LIVE_RENDERERS.add(renderer)
        return renderer
    except Exception as err:  # noqa: BLE001 - GL start-up errors come in many types
        backend = os.environ.get("MUJOCO_GL", "?")
        _, packages = _BACKENDS.get(backend, ((), "the OpenGL libraries for it"))
        raise RenderingUnavailableError(
            f"cannot start offscreen rendering with MUJOCO_GL={backend}: {err}. "
            f"Install `{packages}` (Debian), or set MUJOCO_GL=osmesa after "
            "`apt-get install libosmesa6`"
        ) from err
