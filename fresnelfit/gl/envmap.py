"""Cube-map lookups by OpenGL's ``samplerCube``: the GL reference for fresnelfit.envmap.

The faces are uploaded, with no flip, to a float32 cube texture (faces in GL order +X, -X, +Y,
-Y, +Z, -Z; texel ``(row i, column j)`` of ``faces[k]`` centred at ``t = (i + 1/2)/N``,
``s = (j + 1/2)/N``, see ``shaders/cubemap.glsl``), and GLSL's ``textureLod(samplerCube, r,
lod)`` is evaluated at each direction ``r``, with nearest or linear filtering, seamless across
face edges and corners (moderngl turns GL_TEXTURE_CUBE_MAP_SEAMLESS on when it makes a
context; ``tests/test_gl_cubemap.py`` checks that it is on).

    ctx = fresnelfit.gl.create_context()
    values = fresnelfit.gl.envmap.sample_cube(ctx, faces, directions)  # [..., C] float32

    with fresnelfit.gl.envmap.GLCubeMap(ctx, faces, mipmaps="gl") as cube:  # upload once
        a = cube.sample(directions, filter="nearest")
        b = cube.sample(directions, lod=1.5)  # trilinear

    stl = fresnelfit.gl.envmap.texcoords(ctx, directions, "latlong")  # [..., 3]: s, t, layer

:func:`texcoords` evaluates the direction -> texture-coordinate functions of the GLSL libraries
``cubemap.glsl``, ``latlong.glsl`` and ``sphere.glsl`` (the formulas of fresnelfit.envmap)
through transform feedback.

Two evaluation paths run the same sampler on the same texture (nearest lookups are identical;
linear ones differ by at most about an ulp of 1, as llvmpipe's vertex and fragment stages
round slightly differently; the fragment path's last bit can also depend on the pixel a
direction lands on):

* ``method="fragment"`` (the default, and the fast one): the directions go into a float32 RGBA
  texture of about ``sqrt(n) x sqrt(n)`` texels (``xyz`` = direction, ``w`` = lod), one
  full-screen triangle is drawn into a float32 framebuffer of the same size, and each fragment
  looks up the direction at its own pixel (``texelFetch``) and writes the sampled value, which
  is read back with ``glReadPixels``.
* ``method="transform_feedback"``: one point per direction, sampled in the vertex shader and
  captured by transform feedback, as :mod:`fresnelfit.gl.fresnel` does.

Every call checks ``ctx.error`` before and after its GL work (raising
:class:`~fresnelfit.gl.context.GLError`), draws with blending, culling, depth test and
rasterizer discard off (the context's own flags are restored afterwards, as is the framebuffer
bound before), and releases every GL object it created.

The cube texture (:class:`GLCubeMap`, :class:`FragmentPass`) is written in
``fresnelfit/gl/_cubemap.py`` and re-exported here; the fragment and transform-feedback engines
are those of ``fresnelfit/gl/_gl.py``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import envmap as _envmap
from ._cubemap import (
    FILTERS,
    METHODS,
    FragmentPass,
    GLCubeMap,
    _check_choice,
    _check_directions,
    _real_float32,
)
from ._gl import _check_context, _transform_feedback, fragment_pass
from .shaders import assemble_shader, load_shader_source

if TYPE_CHECKING:
    import moderngl

__all__ = [
    "FILTERS",
    "METHODS",
    "TEXCOORD_KINDS",
    "FragmentPass",
    "GLCubeMap",
    "sample_cube",
    "sample_map",
    "texcoords",
]


# --------------------------------------------------------------------------------------------
# Texture coordinates by the GLSL libraries

#: The parameterizations :func:`texcoords` evaluates: GLSL library and the expression giving
#: ``vec3(s, t, layer)`` of the direction ``r``.
TEXCOORD_KINDS = {
    "cube": ("cubemap.glsl", "cubemap_st(r)"),
    "latlong": ("latlong.glsl", "vec3(latlong_st(r), 0.0)"),
    "sphere": ("sphere.glsl", "vec3(spheremap_st(r), 0.0)"),
    "hemisphere": ("hemisphere.glsl", "vec3(hemisphere_st(r), 0.0)"),
    "dual_paraboloid": ("paraboloid.glsl", "paraboloid_st(r)"),
}


def texcoords(ctx: moderngl.Context, directions, kind: str = "cube") -> np.ndarray:
    """Texture coordinates of ``directions`` by the GLSL library of ``kind`` (on the GPU).

    **Arguments:** ``directions`` real ``[..., 3]``, non-zero, rounded to float32 (not rescaled:
    the functions normalize); ``kind``: ``"cube"`` (``cubemap_st`` of ``cubemap.glsl``: the face
    as GL's sampler chooses it on llvmpipe), ``"latlong"`` (``latlong_st``), ``"sphere"``
    (``spheremap_st``), ``"hemisphere"`` (``hemisphere_st``) or ``"dual_paraboloid"``
    (``paraboloid_st``).

    **Returns:** float32 ``[..., 3]``: ``s``, ``t`` and the layer (the cube face 0..5, the
    paraboloid half 0 or 1, else 0),
    to compare with :meth:`fresnelfit.envmap.AbstractEnvMap.to_texcoords`.
    """
    _check_context(ctx)
    _check_choice(kind, "kind", tuple(TEXCOORD_KINDS))
    d = _real_float32(directions, "directions")
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"directions must have shape [..., 3]; got {d.shape}")
    if (np.abs(d).sum(axis=-1) == 0).any():
        raise ValueError("directions must be non-zero")
    batch = d.shape[:-1]
    if d.size == 0:
        return np.zeros((*batch, 3), dtype=np.float32)
    library, expression = TEXCOORD_KINDS[kind]
    body = (
        "in float in_x;\nin float in_y;\nin float in_z;\nout vec3 out_value;\n"
        f"void main() {{\n    vec3 r = vec3(in_x, in_y, in_z);\n    out_value = {expression};\n}}\n"
    )
    values = _transform_feedback(
        ctx,
        assemble_shader(body, (library,)),
        ["x", "y", "z"],
        d.reshape(-1, 3),
        3,
        what=f"evaluating {kind} texture coordinates at {d.size // 3} directions",
    )
    return values.reshape(*batch, 3)


# --------------------------------------------------------------------------------------------
# Lookups of every map kind

_FRAGMENT_FLAT = """
uniform sampler2DArray image;
uniform sampler2D input0;  // map-frame directions
out vec4 out_value;
void main() {
    vec3 r = texelFetch(input0, ivec2(gl_FragCoord.xy), 0).xyz;
    vec3 stl = %s;
    out_value = textureLod(image, stl, 0.0);
}
"""


def sample_map(ctx: moderngl.Context, envmap, directions, *, filter: str = "linear") -> np.ndarray:
    """Any :mod:`fresnelfit.envmap` map's level 0 sampled by GL at world ``directions``.

    A :class:`~fresnelfit.envmap.CubeMap` goes through :func:`sample_cube` (``samplerCube``,
    seamless); the other kinds are uploaded as a float32 2D texture array (a layer per
    paraboloid half) and sampled with ``textureLod`` at the texture coordinates of their GLSL
    library (:data:`TEXCOORD_KINDS`): ``GL_REPEAT`` across a lat-long map's seam,
    ``GL_CLAMP_TO_EDGE`` elsewhere, as :meth:`fresnelfit.envmap.AbstractEnvMap.sample`.  The
    directions are turned into the map's frame (``d R``) in float64 first.  Lat-long maps must
    use fresnelfit's grid (``convention="fresnelfit"``).

    **Returns:** float32 ``[..., C]`` (C in 1..4).
    """
    import moderngl

    _check_context(ctx)
    _check_choice(filter, "filter", FILTERS)
    if not isinstance(envmap, _envmap.AbstractEnvMap):
        raise TypeError(f"envmap must be a fresnelfit environment map; got {type(envmap).__name__}")
    d = _check_directions(directions)
    batch = d.shape[:-1]
    local = d.reshape(-1, 3).astype(np.float64) @ np.asarray(envmap.rotation, np.float64)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    if isinstance(envmap, _envmap.CubeMap):
        return sample_cube(ctx, np.asarray(envmap.faces), local, filter=filter).reshape(
            *batch, envmap.channels
        )
    if getattr(envmap, "convention", "fresnelfit") != "fresnelfit":
        raise ValueError(
            "GL samples lat-long maps on fresnelfit's grid; resample a "
            f"{envmap.convention!r} map first (envmap.resample)"
        )
    level = np.asarray(envmap.levels[0], np.float32)  # [L, H, W, C]
    layers, h, w, c = level.shape
    if not 1 <= c <= 4:
        raise ValueError(f"envmap must have 1 to 4 channels; got {c}")
    library, expression = TEXCOORD_KINDS[envmap.kind]
    source = load_shader_source(library) + _FRAGMENT_FLAT % expression
    packed = np.zeros((local.shape[0], 4), np.float32)
    packed[:, :3] = local
    texture = ctx.texture_array(
        (w, h, layers), c, np.ascontiguousarray(level).tobytes(), dtype="f4"
    )
    try:
        near = filter == "nearest"
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST) if near else (moderngl.LINEAR,) * 2
        texture.repeat_x = envmap.kind == "latlong"
        texture.repeat_y = False

        def setup(program):
            program["image"].value = 0
            texture.use(0)

        values = fragment_pass(
            ctx,
            assemble_shader(source),
            [packed],
            f"sampling a {envmap.kind} map at {packed.shape[0]} directions ({filter})",
            setup=setup,
        )
    finally:
        texture.release()
    return values[:, :c].reshape(*batch, c)


# --------------------------------------------------------------------------------------------
# One-shot API


def sample_cube(
    ctx: moderngl.Context,
    faces,
    directions,
    *,
    filter: str = "linear",
    lod=None,
    mipmaps=None,
    method: str = "fragment",
) -> np.ndarray:
    """Sample the cube map ``faces`` with GL's ``samplerCube`` at ``directions``.

    Uploads ``faces`` (see :class:`GLCubeMap`), samples (see :meth:`GLCubeMap.sample`) and
    releases everything.  ``mipmaps``: ``None`` means none without ``lod`` and GL's
    (``glGenerateMipmap``) with it; ``"gl"`` or level arrays as in :class:`GLCubeMap`.

    **Arguments:** ``faces`` real ``[6, N, N, C]``, C in 1..4, GL order +X, -X, +Y, -Y, +Z,
    -Z; ``directions`` real ``[..., 3]``, non-zero.

    **Returns:** float32 ``[..., C]``.
    """
    if mipmaps is None and lod is not None:
        mipmaps = "gl"
    with GLCubeMap(ctx, faces, mipmaps=mipmaps) as cube:
        return cube.sample(directions, filter=filter, lod=lod, method=method)
