"""Loading fresnelfit's packaged GLSL and assembling complete shaders from it.

The GLSL libraries in the package folder ``fresnelfit/gl/shaders/`` (``fresnel.glsl``,
``cubemap.glsl``, ...) have no ``#version`` line: they are pasted after the directive by
:func:`assemble_shader`, so several of them can go into one shader.

(This module and the folder share a name; the module is what ``import`` finds, the folder is
reached only through :mod:`importlib.resources`, which is how the files are packaged.)
"""

from __future__ import annotations

import functools
import importlib.resources
import re
from collections.abc import Sequence

from .context import MIN_GL_VERSION

__all__ = ["assemble_shader", "load_shader_source"]

_SHADER_PACKAGE = "fresnelfit.gl"
_SHADER_DIR = "shaders"
_VERSION_RE = re.compile(r"^\s*#\s*version\b", re.MULTILINE)


@functools.cache
def load_shader_source(name: str) -> str:
    """The text of the packaged shader file ``fresnelfit/gl/shaders/<name>``.

    **Arguments:** ``name``: a file name such as ``"fresnel.glsl"`` (no directories).

    **Raises:** ``TypeError`` if ``name`` is not a string; ``ValueError`` if it has a path
    separator or no such file is packaged (the message lists those that are).
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a shader file name (str); got {type(name).__name__}")
    if not name or "/" in name or "\\" in name or name in (".", ".."):
        raise ValueError(f"name must be a bare file name such as 'fresnel.glsl'; got {name!r}")
    folder = importlib.resources.files(_SHADER_PACKAGE).joinpath(_SHADER_DIR)
    resource = folder.joinpath(name)
    if not resource.is_file():
        available = sorted(p.name for p in folder.iterdir() if p.name.endswith(".glsl"))
        raise ValueError(f"no shader named {name!r} in fresnelfit.gl; available: {available}")
    return resource.read_text(encoding="utf-8")


def assemble_shader(body: str, includes: Sequence[str] = (), version: int = MIN_GL_VERSION) -> str:
    """A complete shader: ``#version <version> core``, the packaged ``includes``, then ``body``.

    Included files and ``body`` must not have a ``#version`` line of their own (``ValueError``
    otherwise): the directive must come first and only once.  Each part is preceded by a
    ``#line 1 <k>`` directive (``k`` = 0 for the first include, ``len(includes)`` for ``body``),
    so compiler messages give line numbers within the part; drivers that honour the source
    number report ``k`` too (Mesa prints 0 for every part).

    **Arguments:** ``body``: GLSL source (declarations and ``main``); ``includes``: packaged
    shader file names (:func:`load_shader_source`), pasted in order; ``version``: the GLSL
    version, an int >= 330.

    **Returns:** the shader source, a str.
    """
    if isinstance(version, bool) or not isinstance(version, int) or version < MIN_GL_VERSION:
        raise ValueError(f"version must be an int GLSL version >= {MIN_GL_VERSION}; got {version}")
    if isinstance(includes, str):
        raise TypeError("includes must be a sequence of shader file names, not a single str")
    parts = [(name, load_shader_source(name)) for name in includes]
    parts.append(("body", body))
    out = [f"#version {version} core\n"]
    for k, (name, text) in enumerate(parts):
        if _VERSION_RE.search(text):
            raise ValueError(f"shader part {name!r} must not contain a #version line")
        out.append(f"#line 1 {k}\n{text}\n")
    return "".join(out)
