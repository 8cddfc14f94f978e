"""The OpenGL back end (MUJOCO_GL): a renderer for a model, or one line saying why not.

What fails, and where, depends on the back end: egl without a driver fails when a context
is made; glfw without a display warns when dm_control is first imported and fails later;
an unknown MUJOCO_GL fails on that import.  Each becomes a RenderError naming the back
end, what it said and a hint; warnings from a back end that works are passed on.
"""

from __future__ import annotations

import os
import re
import sys
import warnings

import mujoco

from ..errors import QoselmError


class RenderError(QoselmError, RuntimeError):
    """Rendering is impossible here (one-line message naming the GL backend)."""


_GL_HINTS = {
    "egl": "install Mesa's EGL (libegl1, libgl1-mesa-dri) or a GPU driver",
    "glfw": "glfw needs a display; use MUJOCO_GL=egl off-screen",
    "glx": "glx needs a display; use MUJOCO_GL=egl off-screen",
    "osmesa": "install libosmesa6, or use MUJOCO_GL=egl",
}

_DEFERRED_WARNINGS: list = []  # GL warnings from importing dm_control, shown with errors


def gl_error(what: str, exc: BaseException, caught=()) -> RenderError:
    """A one-line RenderError naming the backend, the backend's own complaint and a hint."""
    backend = os.environ.get("MUJOCO_GL", "(unset)")
    try:  # the value mujoco read when it was imported is the one in use
        from mujoco.rendering.classic import gl_context

        used = str(getattr(gl_context, "_MUJOCO_GL", backend.lower().strip()))
    except ImportError:
        used = backend.lower().strip()
    if used != backend.lower().strip():
        backend = (f"{used or '(unset, so glfw)'}, read when mujoco was imported before "
                   f"qoselm_mj set MUJOCO_GL={backend}")
    said = []
    for w in caught:  # e.g. glfw: "X11: The DISPLAY environment variable is missing"
        text = " ".join(str(w.message).split())
        text = re.sub(r"^\(\d+\) b(['\"])(.*)\1$", r"\2", text)  # glfw: (65550) b'...'
        if text and text not in said:
            said.append(text)
    said.append(" ".join(str(exc).split()) or type(exc).__name__)
    hint = _GL_HINTS.get(used or "glfw")
    return RenderError(f"{what} with MUJOCO_GL={backend}: {'; '.join(said[:2])}"
                       + (f" ({hint})" if hint else ""))


def create_renderer(model: mujoco.MjModel, height: int, width: int,
                    max_geom: int) -> mujoco.Renderer:
    """A mujoco.Renderer (one GL context), or a RenderError that also tells what the back
    end warned about when dm_control was imported (held back by import_task)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            renderer = mujoco.Renderer(model, height, width, max_geom=max_geom)
        except Exception as e:  # context creation fails in backend-specific ways
            raise gl_error("cannot create an OpenGL context", e,
                           _DEFERRED_WARNINGS + list(caught)) from None
    for w in _DEFERRED_WARNINGS + list(caught):  # it worked: pass on the warnings
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    _DEFERRED_WARNINGS.clear()
    return renderer


def import_task():
    """qoselm_mj.world.task, with dm_control's GL set-up failure (raised when dm_control is
    first imported) turned into a RenderError.  What the GL back end warns about on that
    import (glfw: no display) is held back and becomes part of a context error, or is
    shown once a context works."""
    if "qoselm_mj.world.task" in sys.modules:
        return sys.modules["qoselm_mj.world.task"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            from ..world import task
        except ImportError as e:
            if "dm_control" in str(getattr(e, "name", "") or "") or "GL" in str(e):
                raise gl_error("cannot initialise OpenGL", e, caught) from None
            raise
    _DEFERRED_WARNINGS.extend(caught)
    return task
