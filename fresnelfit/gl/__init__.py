"""fresnelfit.gl: the OpenGL reference layer (headless EGL through moderngl).

GLSL ports of fresnelfit's models, evaluated on the GPU (Mesa llvmpipe where there is none),
to cross-check the JAX implementations against what a real shader computes.

* :mod:`fresnelfit.gl.context`: :func:`create_context`, the only place a GL context is made,
  and GL error checking.
* :mod:`fresnelfit.gl.fresnel`: Fresnel reflectance in GLSL through transform feedback.
* :mod:`fresnelfit.gl.envmap`: cube-map lookups by GLSL's ``samplerCube``
  (:func:`~fresnelfit.gl.envmap.sample_cube`, :class:`~fresnelfit.gl.envmap.GLCubeMap`), the
  reference for :mod:`fresnelfit.envmap`.  :func:`~fresnelfit.gl.envmap.sample_map` samples
  every map kind.
* :mod:`fresnelfit.gl.raster`: meshes drawn into a framebuffer object (float32 colour, integer
  triangle ids, float32 depth renderbuffer), the reference for :mod:`fresnelfit.raster`.
* :mod:`fresnelfit.gl.framebuffer`: render targets (float32 colour texture or a cube face,
  float32 depth, completeness checks naming the attachment at fault), copy-to-texture, the
  feedback-loop guard.
* :mod:`fresnelfit.gl.shading`: ``Coated`` and ``Plastic`` in GLSL, the reference for
  :mod:`fresnelfit.shading`.
* :mod:`fresnelfit.gl.render`: scenes drawn by GL from a camera, into cube maps (FBO faces or
  copy-to-texture) and dual-paraboloid maps (the paraboloid vertex shader), the reference for
  :mod:`fresnelfit.render`.
* :mod:`fresnelfit.gl.crosscheck`: every comparison of the above, as ``fresnelfit crosscheck``.
* :mod:`fresnelfit.gl.shaders`: :func:`load_shader_source` and :func:`assemble_shader`, which
  put together the GLSL function libraries of the folder ``shaders/*.glsl`` (no ``#version``
  lines of their own).

Below them, private: ``_gl`` (the ground floor: context checks, GL entry points and enums,
program building, framebuffer binding and status, draw state, transform feedback and the one
fragment-pass engine; it imports only ``context`` and ``shaders``), ``_cubemap`` (the cube
texture behind ``envmap``), ``_scene`` (a scene uploaded and drawn, behind ``render``),
``_checks``, ``_report`` and ``_tolerances`` (behind ``crosscheck``).  No module of the layer
imports another that imports it back.

Importing this package needs no GL: moderngl is imported only when a context is made or used.
"""

from . import crosscheck as crosscheck
from . import envmap as envmap
from . import framebuffer as framebuffer
from . import fresnel as fresnel
from . import raster as raster
from . import render as render
from . import shading as shading
from .context import (
    MIN_GL_VERSION,
    GLError,
    GLUnavailableError,
    check_gl_error,
    create_context,
    gl_info,
)
from .fresnel import evaluate
from .shaders import assemble_shader, load_shader_source

__all__ = [
    "MIN_GL_VERSION",
    "GLError",
    "GLUnavailableError",
    "assemble_shader",
    "check_gl_error",
    "create_context",
    "crosscheck",
    "envmap",
    "evaluate",
    "framebuffer",
    "fresnel",
    "gl_info",
    "load_shader_source",
    "raster",
    "render",
    "shading",
]
