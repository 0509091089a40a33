"""The headless OpenGL context of fresnelfit's reference layer, and GL error checking.

This module is the ONLY place in fresnelfit where a GL context is created: everything else
takes a ``moderngl.Context`` argument.  The context is a standalone (window-less) EGL context,
which on a machine without a GPU is Mesa's llvmpipe software rasterizer.

A standalone context has no default framebuffer.  Every draw call, transform feedback included,
needs a framebuffer bound first (``ctx.simple_framebuffer((1, 1)).use()``); without one GL
raises ``GL_INVALID_FRAMEBUFFER_OPERATION`` and the output buffers are left untouched (zeros),
silently unless ``ctx.error`` is checked.  Code drawing into this context must bind one and
call :func:`check_gl_error` afterwards.

``moderngl`` is imported inside the functions, so importing :mod:`fresnelfit.gl` never fails;
only :func:`create_context` needs a working EGL.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import moderngl

__all__ = [
    "MIN_GL_VERSION",
    "GLError",
    "GLUnavailableError",
    "check_gl_error",
    "create_context",
    "gl_info",
]

#: The lowest OpenGL (core profile) version fresnelfit's shaders are written for, as moderngl's
#: version code: 330 = OpenGL 3.3 / GLSL 3.30.
MIN_GL_VERSION = 330

_EGL_HINT = (
    "fresnelfit's OpenGL reference layer needs a headless EGL driver; on Debian or Ubuntu "
    "install Mesa's with `apt-get install libegl1 libgl1-mesa-dri libegl-mesa0`"
)


class GLUnavailableError(RuntimeError):
    """No OpenGL context of the required version could be created (no EGL, no driver, ...)."""


class GLError(RuntimeError):
    """OpenGL reported an error (``glGetError`` returned something other than GL_NO_ERROR)."""


def _check_require(require) -> int:
    if require is None:
        return MIN_GL_VERSION
    if isinstance(require, bool) or not isinstance(require, int):
        raise TypeError(
            f"require must be an int GL version code such as 330 or 450; got {type(require)}"
        )
    if require < MIN_GL_VERSION:
        raise ValueError(
            f"require must be >= {MIN_GL_VERSION} (OpenGL 3.3 core, the lowest version "
            f"fresnelfit's shaders support); got {require}"
        )
    return require


def create_context(require: int | None = None) -> moderngl.Context:
    """A new standalone (headless) EGL OpenGL context of at least version ``require``.

    **Arguments:** ``require``: moderngl's version code, an int >= 330 (OpenGL 3.3 core);
    ``None`` means 330.

    **Returns:** a ``moderngl.Context``.  It has no framebuffer bound (see the module
    docstring).  The caller owns it and should ``release()`` it when done.

    **Raises:** :class:`GLUnavailableError` if moderngl cannot be imported or the context cannot
    be created (the message includes the underlying error and how to install Mesa's EGL);
    ``TypeError``/``ValueError`` for a bad ``require``.
    """
    version = _check_require(require)
    try:
        import moderngl
    except ImportError as err:  # pragma: no cover - moderngl is a dependency
        raise GLUnavailableError(f"cannot import moderngl ({err}); {_EGL_HINT}") from err
    try:
        return moderngl.create_standalone_context(backend="egl", require=version)
    except Exception as err:
        raise GLUnavailableError(
            f"cannot create a headless OpenGL {version // 100}.{version % 100 // 10} context "
            f"through EGL: {type(err).__name__}: {err}; {_EGL_HINT}"
        ) from err


def gl_info(ctx: moderngl.Context) -> dict[str, Any]:
    """``{"renderer", "vendor", "version", "version_code"}`` of a context, for logs and reports.

    ``version`` is the driver's ``GL_VERSION`` string (e.g. ``"4.5 (Core Profile) Mesa 22.3.6"``)
    and ``version_code`` moderngl's integer code (e.g. 450).
    """
    info = ctx.info
    return {
        "renderer": info["GL_RENDERER"],
        "vendor": info["GL_VENDOR"],
        "version": info["GL_VERSION"],
        "version_code": ctx.version_code,
    }


def check_gl_error(ctx: moderngl.Context, what: str) -> None:
    """Raise :class:`GLError` if the context's GL error flag is set; ``what`` names the work.

    Reading the flag (``ctx.error``) clears it, so call this right before GL work (to catch an
    error left by earlier work) and right after it.
    """
    err = ctx.error
    if err != "GL_NO_ERROR":
        raise GLError(f"OpenGL error {err} {what}")
