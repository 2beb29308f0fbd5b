"""Choose pyglet's OpenGL backend before Miniworld is imported.

Miniworld opens an invisible pyglet window the moment it is imported, which fails on a machine
without a display. pyglet can instead render through EGL with no window system at all
("headless" mode), but only if told so before ``pyglet.gl`` is first imported. This module
makes that choice: EGL when no X display is set, the display otherwise. It also turns off
pyglet's per-call ``glGetError`` check (a debugging aid that costs about a tenth of the
render time) and keeps Mesa's software rasteriser in the calling thread, which is faster for
60 x 80 frames than handing each one to worker threads. Settings the user already made, in
``pyglet.options`` or the environment, are left alone.
"""

from __future__ import annotations

import ctypes.util
import os
import sys

# The shared libraries pyglet loads on Linux, and the Debian/Ubuntu packages providing them.
_GL_LIBRARIES = {
    "GL": "libgl1 libglx-mesa0",
    "GLU": "libglu1-mesa",
}
_EGL_LIBRARIES = {"EGL": "libegl1 libegl-mesa0"}
_ALL_PACKAGES = "libgl1 libglx-mesa0 libglu1-mesa libegl1 libegl-mesa0"


class OpenGLUnavailableError(RuntimeError):
    """No usable OpenGL was found; the message names the system packages to install."""


def wants_headless() -> bool:
    """Whether to render through EGL: on Linux when no X display is set."""
    return sys.platform.startswith("linux") and not os.environ.get("DISPLAY")


def missing_libraries(headless: bool) -> dict[str, str]:
    """The OpenGL libraries pyglet needs that the dynamic loader cannot find.

    Returns a mapping from library name (as in ``libNAME.so``) to the packages providing it.
    Only meaningful on Linux; elsewhere the system OpenGL is always present.
    """
    if not sys.platform.startswith("linux"):
        return {}
    needed = dict(_GL_LIBRARIES)
    if headless:
        needed.update(_EGL_LIBRARIES)
    return {name: pkgs for name, pkgs in needed.items() if ctypes.util.find_library(name) is None}


def install_hint(missing: dict[str, str] | None = None) -> str:
    """A human-readable sentence saying which packages to install."""
    if missing:
        libs = ", ".join(f"lib{name}.so" for name in missing)
        pkgs = " ".join(dict.fromkeys(" ".join(missing.values()).split()))
        return f"missing {libs}; install them with: sudo apt-get install {pkgs}"
    return (
        f"on Debian/Ubuntu install Mesa's OpenGL and EGL with: sudo apt-get install {_ALL_PACKAGES}"
    )


def configure_pyglet() -> bool:
    """Set pyglet's options for offscreen rendering; returns whether EGL headless is used.

    Must run before ``pyglet.gl`` (and so Miniworld) is imported; if it already was, nothing
    is changed. Loads no OpenGL library (:func:`import_miniworld` does).
    """
    headless = wants_headless()
    os.environ.setdefault("LP_NUM_THREADS", "0")

    import pyglet

    if "pyglet.gl" in sys.modules:
        return bool(pyglet.options["headless"])
    if "PYGLET_DEBUG_GL" not in os.environ:
        pyglet.options["debug_gl"] = False
    if headless and "PYGLET_HEADLESS" not in os.environ:
        pyglet.options["headless"] = True
    return bool(pyglet.options["headless"])


def import_miniworld():
    """Import Miniworld (which opens its OpenGL context) with a helpful error on failure:
    :class:`OpenGLUnavailableError`, naming the packages of a missing library."""
    import pyglet

    missing = missing_libraries(bool(pyglet.options["headless"]))
    if missing:
        raise OpenGLUnavailableError(f"OpenGL cannot be loaded: {install_hint(missing)}")
    try:
        import miniworld
    except Exception as err:  # pyglet raises many kinds of errors when no GL context opens
        import pyglet

        if pyglet.options["headless"]:
            hint = install_hint()
            mode = "EGL (headless)"
        else:
            mode = f"the X display {os.environ.get('DISPLAY')!r}"
            hint = "unset DISPLAY to render headless through EGL"
            if type(err).__name__ != "NoSuchDisplayException":
                hint = f"{install_hint()}, or {hint}"
        raise OpenGLUnavailableError(
            f"could not open an OpenGL context through {mode}: {err!r}; {hint}"
        ) from err
    return miniworld
