"""The float32 cube texture behind :mod:`fresnelfit.gl.envmap`: :class:`GLCubeMap` (faces and
mip levels uploaded, sampled by GLSL's ``samplerCube``), :class:`FragmentPass` (its fragment
path split into steps), the argument checks every lookup shares, and mip levels written and
read back (``glTexSubImage2D``, ``glGetTexImage``).

The public names are those of :mod:`fresnelfit.gl.envmap`, which documents the two evaluation
paths; :mod:`fresnelfit.gl.render` renders into such textures and reads them with
:func:`read_cube`.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ._gl import (
    GL_FLOAT,
    GL_FORMATS,
    GL_TEXTURE_CUBE_MAP_POSITIVE_X,
    INT,
    UINT,
    VERTEX_FULLSCREEN,
    ElementPass,
    Releasable,
    _build_program,
    _capture,
    _check_context,
    _gl,
    _is_live,
)
from .context import check_gl_error
from .shaders import assemble_shader

if TYPE_CHECKING:
    import moderngl

__all__ = ["FILTERS", "METHODS", "FragmentPass", "GLCubeMap", "read_cube"]

#: Filters :meth:`GLCubeMap.sample` accepts.
FILTERS = ("linear", "nearest")
#: Evaluation paths :meth:`GLCubeMap.sample` accepts; the first is the default.
METHODS = ("fragment", "transform_feedback")

_FRAGMENT_LOOKUP = """
uniform samplerCube cube;
uniform sampler2D input0;  // xyz: direction, w: lod
out vec4 out_value;
void main() {
    vec4 d = texelFetch(input0, ivec2(gl_FragCoord.xy), 0);
    out_value = cubemap_sample(cube, d.xyz, d.w);
}
"""

_VERTEX_LOOKUP = """
uniform samplerCube cube;
in vec4 in_direction_lod;  // xyz: direction, w: lod
out vec4 out_value;
void main() {
    out_value = cubemap_sample(cube, in_direction_lod.xyz, in_direction_lod.w);
}
"""


# --------------------------------------------------------------------------------------------
# Argument checks


def _real_array(x, name: str) -> np.ndarray:
    """``x`` as an ndarray of finite reals (float or int, not bool); TypeError/ValueError else."""
    a = np.asarray(x)
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be an array of real numbers; got dtype {a.dtype}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite; got NaN or Inf")
    return a


def _real_float32(x, name: str) -> np.ndarray:
    """``x`` as contiguous float32, checked as by :func:`_real_array` and for float32 overflow."""
    a = _real_array(x, name)
    with np.errstate(over="ignore"):  # reported below, by name
        out = np.ascontiguousarray(a, dtype=np.float32)
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be representable in float32; it overflows")
    return out


def _check_faces(faces, name: str = "faces", size: int | None = None, channels=None):
    """``faces`` as float32 ``[6, N, N, C]``; N == ``size`` and C == ``channels`` if given."""
    f = _real_float32(faces, name)
    if f.ndim != 4 or f.shape[0] != 6:
        raise ValueError(f"{name} must have shape [6, N, N, C] (GL face order); got {f.shape}")
    if f.shape[1] != f.shape[2]:
        raise ValueError(f"{name} must be square, [6, N, N, C]; got {f.shape[1]}x{f.shape[2]}")
    if not 1 <= f.shape[3] <= 4:
        raise ValueError(f"{name} must have 1 to 4 channels (last axis); got {f.shape[3]}")
    if f.shape[1] == 0:
        raise ValueError(f"{name} must have N >= 1 texels per side; got {f.shape}")
    if size is not None and f.shape[1:] != (size, size, channels):
        raise ValueError(f"{name} must have shape {(6, size, size, channels)}; got {f.shape}")
    return f


def _check_choice(value, name: str, choices: Sequence[str]) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a str, one of {list(choices)}; got {type(value).__name__}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}; got {value!r}")
    return value


def _check_directions(directions) -> np.ndarray:
    """Float32 ``[..., 3]`` directions, each scaled by a power of two: max |component| in [1/2, 1).

    The scaling is exact (it changes exponents only) and changes no lookup: the cube mapping
    divides by the major component.  It is done before rounding to float32, so huge and tiny
    inputs neither overflow nor lose bits as float32 subnormals, and no driver sees subnormals
    (which some flush to zero).  Float32 input is therefore passed on exactly, up to the scale.
    """
    d = _real_array(directions, "directions")
    if d.ndim == 0 or d.shape[-1] != 3:
        raise ValueError(f"directions must have shape [..., 3]; got {d.shape}")
    d = d.astype(np.float64)
    a = np.abs(d)
    major = np.maximum(np.maximum(a[..., 0], a[..., 1]), a[..., 2])  # faster than max(axis=-1)
    if (major == 0).any():
        idx = tuple(int(i) for i in np.argwhere(major == 0)[0])
        raise ValueError(f"directions must be non-zero; directions{list(idx)} is (0, 0, 0)")
    _, exponent = np.frexp(major)
    scale = np.ldexp(1.0, -exponent)  # float64 products by powers of two: exact
    return np.ascontiguousarray(d * scale[..., None], dtype=np.float32)


def _check_lod(lod, batch: tuple[int, ...]) -> np.ndarray:
    """``lod`` (a number or an array broadcasting to ``batch``) as float32 of shape ``batch``."""
    arr = _real_float32(lod, "lod")
    try:
        return np.broadcast_to(arr, batch)
    except ValueError:
        raise ValueError(
            f"lod must be a number or broadcast to the directions' batch shape {batch}; "
            f"got shape {arr.shape}"
        ) from None


def _full_chain(size: int) -> int:
    """Mip levels below level 0 of an N x N texture: floor(log2 N)."""
    return size.bit_length() - 1


# --------------------------------------------------------------------------------------------
# Mip levels written and read


def _write_level(texture: moderngl.TextureCube, level: int, faces: np.ndarray) -> None:
    """Overwrite mip ``level`` (already allocated) of a float cube texture with ``faces``.

    moderngl writes level 0 only; this calls ``glTexSubImage2D`` for each face.
    """
    sub_image = _gl(
        "glTexSubImage2D", None, UINT, INT, INT, INT, INT, INT, UINT, UINT, ctypes.c_void_p
    )
    texture.use(0)  # glActiveTexture(GL_TEXTURE0); glBindTexture(GL_TEXTURE_CUBE_MAP, ...)
    n, channels = faces.shape[1], faces.shape[3]
    for k in range(6):
        face = np.ascontiguousarray(faces[k], dtype=np.float32)
        sub_image(
            GL_TEXTURE_CUBE_MAP_POSITIVE_X + k,
            level,
            0,
            0,
            n,
            n,
            GL_FORMATS[channels],
            GL_FLOAT,
            face.ctypes.data,
        )


def read_cube(cube, channels: int = 4, *, all_levels: bool = False) -> list[np.ndarray]:
    """A float32 cube texture's faces: ``[6, N, N, channels]`` per mip level (level 0 only
    unless ``all_levels``), texel row ``i`` at ``t = (i + 1/2) / N``."""
    get_image = _gl("glGetTexImage", None, UINT, INT, UINT, UINT, ctypes.c_void_p)
    n = cube.size[0]
    levels = n.bit_length() if all_levels else 1
    out = []
    cube.use(0)
    for level in range(levels):
        side = max(1, n >> level)
        faces = np.empty((6, side, side, 4), np.float32)
        for k in range(6):
            get_image(
                GL_TEXTURE_CUBE_MAP_POSITIVE_X + k,
                level,
                GL_FORMATS[4],
                GL_FLOAT,
                faces[k].ctypes.data,
            )
        out.append(faces[..., :channels].copy())
    return out


# --------------------------------------------------------------------------------------------
# The cube texture


class GLCubeMap(Releasable):
    """A float32 cube texture on a GL context, sampled by GLSL's ``samplerCube``.

    **Arguments:** ``ctx``: a context from :func:`fresnelfit.gl.create_context`; ``faces``:
    real ``[6, N, N, C]`` (NumPy or JAX; C in 1..4; GL face order), stored as float32 with no
    flip; ``mipmaps``: ``None`` (level 0 only: :meth:`sample` then refuses ``lod``), ``"gl"``
    (the full chain built by ``glGenerateMipmap``; Mesa averages 2x2 texels) or a sequence of
    arrays for levels 1, 2, ..., L, level ``l`` of shape ``[6, max(1, N >> l), same, C]``
    (``L <= floor(log2 N)``; a shorter chain sets GL_TEXTURE_MAX_LEVEL to ``L``).

    Use it as a context manager or call :meth:`release`; it holds the texture and, once used,
    the shader programs.  Attributes: ``ctx``, ``size`` (N), ``channels`` (C), ``levels`` (mip
    levels stored, 1 without mipmaps), ``mipmapped`` (whether ``mipmaps`` was given).
    """

    def __init__(self, ctx: moderngl.Context, faces, *, mipmaps=None):
        _check_context(ctx)
        f = _check_faces(faces)
        self.ctx = ctx
        self.size, self.channels = f.shape[1], f.shape[3]
        chain = self._check_mipmaps(mipmaps)
        limit = ctx.info["GL_MAX_CUBE_MAP_TEXTURE_SIZE"]
        if self.size > limit:
            raise ValueError(f"faces must be at most {limit} texels a side here; got {self.size}")
        self._programs: dict[str, moderngl.Program] = {}
        self._vao_fragment = None
        check_gl_error(ctx, "was pending before uploading a cube map (left by earlier GL work)")
        self._texture = ctx.texture_cube((self.size, self.size), self.channels, dtype="f4")
        try:
            self._upload(f, mipmaps, chain)
            check_gl_error(ctx, "while uploading a cube map")
        except BaseException:
            self._texture.release()
            raise

    def _check_mipmaps(self, mipmaps) -> list[np.ndarray] | None:
        if mipmaps is None or (isinstance(mipmaps, str) and mipmaps == "gl"):
            return None
        if isinstance(mipmaps, str):
            raise ValueError(f"mipmaps must be None, 'gl' or a sequence of arrays; got {mipmaps!r}")
        if not isinstance(mipmaps, Sequence) or len(mipmaps) == 0:
            raise TypeError("mipmaps must be None, 'gl' or a non-empty sequence of level arrays")
        if len(mipmaps) > _full_chain(self.size):
            raise ValueError(
                f"mipmaps has {len(mipmaps)} levels; an N = {self.size} cube has at most "
                f"{_full_chain(self.size)} below level 0"
            )
        return [
            _check_faces(level, f"mipmaps[{k}]", max(1, self.size >> (k + 1)), self.channels)
            for k, level in enumerate(mipmaps)
        ]

    def _upload(self, faces: np.ndarray, mipmaps, chain: list[np.ndarray] | None) -> None:
        for k in range(6):
            self._texture.write(k, faces[k])
        self.mipmapped = mipmaps is not None
        if mipmaps is None:
            self.levels = 1
        elif chain is None:  # "gl"
            self._texture.build_mipmaps()
            self.levels = _full_chain(self.size) + 1
        else:
            self._texture.build_mipmaps(0, len(chain))  # allocates the levels, sets MAX_LEVEL
            for level, data in enumerate(chain, start=1):
                _write_level(self._texture, level, data)
            self.levels = len(chain) + 1

    # ---------------------------------------------------------------------------------------

    def _set_filter(self, filter: str) -> None:
        import moderngl

        _check_choice(filter, "filter", FILTERS)
        near = filter == "nearest"
        if self.levels == 1:
            minify = moderngl.NEAREST if near else moderngl.LINEAR
        else:
            minify = moderngl.NEAREST_MIPMAP_LINEAR if near else moderngl.LINEAR_MIPMAP_LINEAR
        self._texture.filter = (minify, moderngl.NEAREST if near else moderngl.LINEAR)

    def _program(self, method: str) -> moderngl.Program:
        if method not in self._programs:
            what = f"cube-map lookups ({method})"
            if method == "fragment":
                program = _build_program(
                    self.ctx,
                    what,
                    vertex_shader=assemble_shader(VERTEX_FULLSCREEN),
                    fragment_shader=assemble_shader(_FRAGMENT_LOOKUP, ("cubemap.glsl",)),
                )
            else:
                program = _build_program(
                    self.ctx,
                    what,
                    vertex_shader=assemble_shader(_VERTEX_LOOKUP, ("cubemap.glsl",)),
                    varyings=["out_value"],
                )
            program["cube"] = 0
            self._programs[method] = program
        return self._programs[method]

    def _fragment_vao(self) -> moderngl.VertexArray:
        if self._vao_fragment is None:
            self._vao_fragment = self.ctx.vertex_array(self._program("fragment"), [])
        return self._vao_fragment

    def _direction_lod(self, directions, lod) -> tuple[np.ndarray, tuple[int, ...]]:
        """Checked inputs packed as float32 ``[n, 4]`` (xyz, lod), and the batch shape."""
        if not _is_live(self._texture):
            raise ValueError("this GLCubeMap has been released")
        d = _check_directions(directions)
        batch = d.shape[:-1]
        if lod is not None and not self.mipmapped:
            raise ValueError(
                "lod needs mip levels; this cube map was made with mipmaps=None "
                "(pass mipmaps='gl' or the level arrays)"
            )
        packed = np.empty((*batch, 4), dtype=np.float32)
        packed[..., :3] = d
        packed[..., 3] = 0.0 if lod is None else _check_lod(lod, batch)
        return packed.reshape(-1, 4), batch

    # ---------------------------------------------------------------------------------------

    def sample(
        self, directions, *, filter: str = "linear", lod=None, method: str = "fragment"
    ) -> np.ndarray:
        """``textureLod(samplerCube, r, lod)`` at each direction ``r``.

        **Arguments:** ``directions``: real ``[..., 3]``, non-zero (need not be unit length),
        rounded to float32; ``filter``: the filter within a mip level, ``"linear"`` (bilinear,
        seamless; GL_LINEAR) or ``"nearest"`` (the texel the direction falls in; GL_NEAREST);
        ``lod``: ``None`` (level 0) or a level of detail, a number or an array broadcasting to
        the batch shape (needs mip levels), clamped by GL to ``[0, levels - 1]``: the two
        levels around it are each filtered and blended linearly (GL_LINEAR_MIPMAP_LINEAR or
        GL_NEAREST_MIPMAP_LINEAR), as :meth:`fresnelfit.envmap.CubeMap.sample` does;
        ``method``: ``"fragment"`` (default, faster) or ``"transform_feedback"``.

        **Returns:** float32 ``[..., C]``.

        **Raises:** ``ValueError``/``TypeError`` for bad arguments;
        :class:`~fresnelfit.gl.context.GLError` if GL reports an error.
        """
        _check_choice(method, "method", METHODS)
        _check_choice(filter, "filter", FILTERS)
        packed, batch = self._direction_lod(directions, lod)
        if packed.shape[0] == 0:
            return np.zeros((*batch, self.channels), dtype=np.float32)
        if method == "fragment":
            with self._fragment_pass(packed, filter) as job:
                values = job.run()
        else:
            self._set_filter(filter)
            values = self._transform_feedback(packed)
        return values.reshape(*batch, self.channels)

    def fragment_pass(self, directions, *, filter: str = "linear", lod=None) -> FragmentPass:
        """The fragment path split into steps, for timing: directions uploaded, nothing drawn.

        **Returns:** a :class:`FragmentPass` (a context manager) whose ``run()`` draws and
        reads back float32 ``[n, C]`` for the ``n`` directions, flattened in C order.
        """
        _check_choice(filter, "filter", FILTERS)
        packed, _ = self._direction_lod(directions, lod)
        if packed.shape[0] == 0:
            raise ValueError("directions must hold at least one direction")
        return self._fragment_pass(packed, filter)

    def _fragment_pass(self, packed: np.ndarray, filter: str) -> FragmentPass:
        check_gl_error(self.ctx, "was pending before cube-map lookups (left by earlier GL work)")
        return FragmentPass(self, packed, filter)

    def _transform_feedback(self, packed: np.ndarray) -> np.ndarray:
        ctx, what = self.ctx, f"sampling a cube map at {packed.shape[0]} directions"
        check_gl_error(ctx, f"was pending before {what} (left by earlier GL work)")
        program = self._program("transform_feedback")
        self._texture.use(0)
        values = _capture(ctx, program, packed, ("4f", "in_direction_lod"), 4, what)
        return values[:, : self.channels].copy()

    # ---------------------------------------------------------------------------------------

    def release(self) -> None:
        """Release the texture and the programs (idempotent)."""
        if self._vao_fragment is not None:
            self._vao_fragment.release()
            self._vao_fragment = None
        for program in self._programs.values():
            program.release()
        self._programs.clear()
        if _is_live(self._texture):
            self._texture.release()


class FragmentPass(Releasable):
    """Cube-map lookups by the fragment path, prepared: direction textures and framebuffers.

    Made by :meth:`GLCubeMap.fragment_pass`; draws with its ``filter``.  The directions are
    split into passes of at most 4096 x 4096; each pass has a float32 RGBA direction texture
    (uploaded on creation) and a float32 RGBA renderbuffer of the same size to draw into.
    :meth:`draw` draws every pass and waits for GL (``ctx.finish``), :meth:`read` reads the
    values back, :meth:`run` does both.  Use it as a context manager or call :meth:`release`
    (it does not release the cube map).
    """

    def __init__(self, cube: GLCubeMap, packed: np.ndarray, filter: str):
        self.cube, self.ctx, self.filter = cube, cube.ctx, filter
        self.count = packed.shape[0]
        what = f"looking up a cube map at {self.count} directions"
        self._job = ElementPass(self.ctx, [packed], what)

    def draw(self) -> None:
        """Draw every pass and wait until GL has finished (``ctx.finish``)."""
        self.cube._set_filter(self.filter)
        self._job.draw(self.cube._fragment_vao(), setup=lambda _: self.cube._texture.use(0))

    def read(self) -> np.ndarray:
        """The values drawn, float32 ``[n, C]``."""
        return self._job.read(self.cube.channels)

    def run(self) -> np.ndarray:
        """:meth:`draw` then :meth:`read`: float32 ``[n, C]``."""
        self.draw()
        return self.read()

    def release(self) -> None:
        """Release the direction textures, renderbuffers and framebuffers (idempotent)."""
        self._job.release()
