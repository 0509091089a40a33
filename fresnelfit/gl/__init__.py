"""fresnelfit.gl: the OpenGL reference layer (headless EGL through moderngl).

GLSL ports of fresnelfit's models, evaluated on the GPU (Mesa llvmpipe where there is none),
to cross-check the JAX implementations against what a real shader computes.

* :mod:`fresnelfit.gl.context`: :func:`create_context`, the only place a GL context is made,
  and GL error checking.
* :mod:`fresnelfit.gl.fresnel`: Fresnel reflectance in GLSL through transform feedback.
* ``shaders/*.glsl``: GLSL function libraries without ``#version`` lines, put together by
  :func:`assemble_shader`.

Importing this package needs no GL: moderngl is imported only when a context is made or used.
"""

from . import fresnel as fresnel
from .context import (
    MIN_GL_VERSION,
    GLError,
    GLUnavailableError,
    check_gl_error,
    create_context,
    gl_info,
)
from .fresnel import assemble_shader, evaluate, load_shader_source

__all__ = [
    "MIN_GL_VERSION",
    "GLError",
    "GLUnavailableError",
    "assemble_shader",
    "check_gl_error",
    "create_context",
    "evaluate",
    "fresnel",
    "gl_info",
    "load_shader_source",
]
