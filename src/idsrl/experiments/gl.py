"""The OpenGL backend MuJoCo renders with offscreen: :func:`select_gl_backend` picks it (EGL,
else OSMesa) by probing each in a short subprocess, and records it in ``MUJOCO_GL``, for
:func:`idsrl.experiments.video.record_video` to call before an env first renders.

When ``MUJOCO_GL`` is read (mujoco 3.x/4.x, Gymnasium 1.x):

* ``import mujoco`` reads it once and binds ``mujoco.GLContext`` (and so ``mujoco.Renderer``)
  to that backend, GLFW when it is unset; an invalid value, or ``osmesa`` without the OSMesa
  library, makes the import itself fail. Changing it later does not rebind those names.
* Gymnasium's ``MujocoRenderer`` does not use ``mujoco.GLContext``: it reads ``MUJOCO_GL``
  again when an env first renders and imports ``mujoco.egl`` / ``mujoco.osmesa`` itself. So for
  Gymnasium's MuJoCo envs it is enough to set ``MUJOCO_GL`` before the first ``render()``,
  even if mujoco (or the env) was imported earlier with another backend.
* What is fixed for the process is PyOpenGL's platform: ``mujoco.egl`` / ``mujoco.osmesa`` set
  ``PYOPENGL_PLATFORM`` and PyOpenGL picks its platform once, at its first import. After one
  backend has rendered, the other cannot be loaded in the same process, and
  :func:`select_gl_backend` says so instead of choosing it. (PyOpenGL 3 has a platform per
  backend; PyOpenGL 4 one ``linux`` platform for EGL and GLX, which still excludes OSMesa.)
* dm_control (``dm_control/...`` ids, through shimmy) reads ``MUJOCO_GL`` when dm_control is
  first imported, so :func:`~idsrl.experiments.video.record_video` selects the backend before
  it builds such an env.
"""

from __future__ import annotations

import os
import subprocess
import sys

from idsrl.errors import ConfigError, EnvError

__all__ = ["GL_BACKENDS", "select_gl_backend"]

GL_BACKENDS = ("egl", "osmesa")
"""The offscreen backends :func:`select_gl_backend` probes, in this order."""

PROBE_TIMEOUT_S = 30.0
"""How long one backend's probe subprocess may take (importing mujoco is most of it)."""

# Gymnasium's MujocoRenderer knows exactly these MUJOCO_GL values (case-sensitive).
_GYMNASIUM_BACKENDS = ("egl", "osmesa", "glfw")

# Creates a tiny context of the backend named by MUJOCO_GL and makes it current.
_PROBE = "import mujoco\nctx = mujoco.GLContext(16, 16)\nctx.make_current()\nctx.free()\n"

_FIX_HINT = (
    "install the EGL (e.g. apt install libegl1) or OSMesa (e.g. apt install libosmesa6) "
    "libraries, or set MUJOCO_GL to a backend that works on this machine"
)


def select_gl_backend() -> str:
    """The OpenGL backend MuJoCo renders with offscreen, set in ``os.environ["MUJOCO_GL"]``.

    A ``MUJOCO_GL`` that is already set is respected (it must be one that Gymnasium's
    renderer accepts: ``egl``, ``osmesa`` or ``glfw``). Otherwise ``egl`` and then ``osmesa``
    are each probed in a subprocess that imports mujoco and makes a small ``GLContext``
    current; the first that works is set and returned. A backend that cannot load in this
    process because PyOpenGL is already set up for another platform is not chosen (see the
    module docstring: that, not the time mujoco was imported, is what fixes the backend).

    Raises:
        ConfigError: ``MUJOCO_GL`` holds a value Gymnasium's renderer does not accept.
        EnvError: no backend works (the message names each one tried and why it failed), or
            ``MUJOCO_GL`` names a backend PyOpenGL in this process can no longer load.
    """
    chosen = os.environ.get("MUJOCO_GL", "")
    fixed = _pyopengl_platform()
    if chosen:
        if chosen not in _GYMNASIUM_BACKENDS:
            raise ConfigError(
                f"MUJOCO_GL={chosen!r} is not a backend Gymnasium's MuJoCo renderer accepts "
                f"({', '.join(_GYMNASIUM_BACKENDS)}); set one of those, or unset it to let "
                f"idsrl probe {' and '.join(GL_BACKENDS)}"
            )
        if chosen in GL_BACKENDS and not _platform_serves(fixed, chosen):
            raise EnvError(
                f"MUJOCO_GL={chosen} cannot load in this process: "
                f"{_platform_note(fixed)}; run in a fresh process with "
                f"MUJOCO_GL={_backend_of(fixed)}, or set MUJOCO_GL={chosen} before anything "
                "imports OpenGL"
            )
        return chosen
    failures = []
    for backend in GL_BACKENDS:
        reason = _probe(backend) if _platform_serves(fixed, backend) else _platform_note(fixed)
        if reason is None:
            os.environ["MUJOCO_GL"] = backend
            return backend
        failures.append(f"MUJOCO_GL={backend}: {reason}")
    raise EnvError(
        f"no offscreen OpenGL backend works for MuJoCo rendering (tried {'; '.join(failures)}); "
        f"{_FIX_HINT}"
    )


def _pyopengl_platform() -> str | None:
    """PyOpenGL's platform (``egl``, ``osmesa``, ``glx``; ``linux`` in PyOpenGL 4) if it is
    fixed for this process: chosen by its import, or about to be chosen from
    ``PYOPENGL_PLATFORM``."""
    platform_module = sys.modules.get("OpenGL.platform")
    platform = getattr(platform_module, "PLATFORM", None)
    if platform is not None:
        return type(platform).__name__.removesuffix("Platform").lower()
    value = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    return value or None


_LINUX_PLATFORM_BACKENDS = ("egl", "glfw")
"""The backends PyOpenGL >= 4's ``linux`` platform serves: one class for GLX and EGL contexts,
chosen at run time, which the ``egl``, ``glx`` and ``linux`` platform keys all select."""


def _platform_serves(platform: str | None, backend: str) -> bool:
    """Whether MuJoCo's ``backend`` can load beside PyOpenGL's ``platform`` of this process.

    ``None`` (no platform chosen yet) allows every backend. PyOpenGL 3 has one platform per
    backend (``egl``, ``osmesa``, ``glx``); PyOpenGL 4 has one ``linux`` platform for EGL and
    GLX contexts alike, so after an EGL render it reads ``linux`` and EGL still works."""
    if platform is None or platform == backend:
        return True
    return platform == "linux" and backend in _LINUX_PLATFORM_BACKENDS


def _backend_of(platform: str | None) -> str:
    """The MUJOCO_GL value that works with PyOpenGL's ``platform`` (for error messages)."""
    return "egl" if platform == "linux" else str(platform)


def _platform_note(platform: str | None) -> str:
    return (
        f"PyOpenGL in this process is set up for the {platform} platform (PYOPENGL_PLATFORM, "
        "or an earlier import of OpenGL; it is chosen once per process)"
    )


def _probe(backend: str) -> str | None:
    """``None`` if ``backend`` can make a GL context current, else a one-line reason."""
    env = dict(os.environ, MUJOCO_GL=backend)
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return f"the probe timed out after {PROBE_TIMEOUT_S:g} s"
    except OSError as exc:
        return f"could not start the probe: {exc}"
    if done.returncode == 0:
        return None
    lines = [line.strip() for line in done.stderr.splitlines() if line.strip()]
    reason = lines[-1] if lines else f"the probe exited with status {done.returncode}"
    return reason if len(reason) <= 200 else reason[:197] + "..."
