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
"""

from __future__ import annotations

import contextlib
import ctypes
import math
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

from .context import GLError, check_gl_error
from .fresnel import _bound_framebuffer, _check_context, _is_live, _transform_feedback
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

#: Filters :meth:`GLCubeMap.sample` accepts.
FILTERS = ("linear", "nearest")
#: Evaluation paths :meth:`GLCubeMap.sample` accepts; the first is the default.
METHODS = ("fragment", "transform_feedback")

# The largest side of one fragment pass (directions per draw: its square, 16.7 M); more
# directions are drawn in several passes.  Bounded by GL's texture/renderbuffer limits too.
_MAX_PASS_SIDE = 4096

_GL_FLOAT = 0x1406
_GL_FORMATS = {1: 0x1903, 2: 0x8227, 3: 0x1907, 4: 0x1908}  # RED, RG, RGB, RGBA
_GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515

_VERTEX_FULLSCREEN = """
// One triangle covering the viewport: (-1, -1), (3, -1), (-1, 3).
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
"""

_FRAGMENT_LOOKUP = """
uniform samplerCube cube;
uniform sampler2D directions;  // xyz: direction, w: lod
out vec4 out_value;
void main() {
    vec4 d = texelFetch(directions, ivec2(gl_FragCoord.xy), 0);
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
# GL helpers


def _gl_function(name: str, restype, *argtypes):
    """A core GL entry point of the current (EGL) context, through ``eglGetProcAddress``."""
    try:
        egl = ctypes.CDLL("libEGL.so.1")
    except OSError as err:  # pragma: no cover - an EGL context exists, so libEGL does
        raise GLError(f"cannot load libEGL.so.1 to find {name}: {err}") from err
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    address = egl.eglGetProcAddress(name.encode())
    if not address:
        raise GLError(f"eglGetProcAddress found no {name}")
    return ctypes.CFUNCTYPE(restype, *argtypes)(address)


def _write_level(texture: moderngl.TextureCube, level: int, faces: np.ndarray) -> None:
    """Overwrite mip ``level`` (already allocated) of a float cube texture with ``faces``.

    moderngl writes level 0 only; this calls ``glTexSubImage2D`` for each face.
    """
    sub_image = _gl_function(
        "glTexSubImage2D",
        None,
        *([ctypes.c_uint, ctypes.c_int] + [ctypes.c_int] * 4 + [ctypes.c_uint] * 2),
        ctypes.c_void_p,
    )
    texture.use(0)  # glActiveTexture(GL_TEXTURE0); glBindTexture(GL_TEXTURE_CUBE_MAP, ...)
    n, channels = faces.shape[1], faces.shape[3]
    for k in range(6):
        face = np.ascontiguousarray(faces[k], dtype=np.float32)
        sub_image(
            _GL_TEXTURE_CUBE_MAP_POSITIVE_X + k,
            level,
            0,
            0,
            n,
            n,
            _GL_FORMATS[channels],
            _GL_FLOAT,
            face.ctypes.data,
        )


def _build_program(ctx: moderngl.Context, what: str, **shaders) -> moderngl.Program:
    try:
        return ctx.program(**shaders)
    except Exception as err:  # moderngl.Error carries the compiler log
        raise GLError(f"cannot build the shader for {what}: {err}") from err


def _framebuffer(ctx: moderngl.Context, attachment, what: str) -> moderngl.Framebuffer:
    """A framebuffer on ``attachment``, GLError if GL finds it incomplete."""
    try:
        return ctx.framebuffer(color_attachments=[attachment])
    except Exception as err:  # moderngl checks glCheckFramebufferStatus
        raise GLError(f"the float32 framebuffer for {what} is not usable: {err}") from err


def _unbind_released_framebuffer(ctx: moderngl.Context) -> None:
    """Bind framebuffer 0 if the bound one has been released (or none was bound).

    moderngl rebinds the bound framebuffer after creating one and at the end of a scope; a
    released one makes that raise GL_INVALID_OPERATION.
    """
    if not _is_live(ctx.fbo):
        ctx.detect_framebuffer(0).use()


@contextlib.contextmanager
def _drawing_into(ctx: moderngl.Context, fbo: moderngl.Framebuffer) -> Iterator[None]:
    """Bind ``fbo`` with every enable flag off; restore the flags and the previous binding.

    moderngl's scope restores the framebuffer bound before it; a released one left bound would
    make that fail, so it is replaced by framebuffer 0 first (see
    :func:`fresnelfit.gl.fresnel._bound_framebuffer`).
    """
    import moderngl

    _unbind_released_framebuffer(ctx)
    scope = ctx.scope(fbo, enable_only=moderngl.NOTHING)
    try:
        with scope:
            yield
    finally:
        scope.release()


def _pass_side(ctx: moderngl.Context) -> int:
    info = ctx.info
    limits = (
        _MAX_PASS_SIDE,
        info["GL_MAX_TEXTURE_SIZE"],
        info["GL_MAX_RENDERBUFFER_SIZE"],
        *info["GL_MAX_VIEWPORT_DIMS"],
    )
    return int(min(limits))


def _pass_shape(count: int, max_side: int) -> tuple[int, int]:
    """(width, height) of a pass for ``count`` directions: about square, holding them all."""
    width = min(max(1, math.isqrt(count - 1) + 1), max_side)
    return width, -(-count // width)


# --------------------------------------------------------------------------------------------
# The cube texture


class GLCubeMap:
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
                    vertex_shader=assemble_shader(_VERTEX_FULLSCREEN),
                    fragment_shader=assemble_shader(_FRAGMENT_LOOKUP, ("cubemap.glsl",)),
                )
                program["directions"] = 1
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
        import moderngl

        ctx, what = self.ctx, f"sampling a cube map at {packed.shape[0]} directions"
        check_gl_error(ctx, f"was pending before {what} (left by earlier GL work)")
        program = self._program("transform_feedback")
        with contextlib.ExitStack() as stack:
            vbo = ctx.buffer(packed.tobytes())
            stack.callback(vbo.release)
            vao = ctx.vertex_array(program, [(vbo, "4f", "in_direction_lod")])
            stack.callback(vao.release)
            out = ctx.buffer(reserve=packed.shape[0] * 16)
            stack.callback(out.release)
            self._texture.use(0)
            with _bound_framebuffer(ctx):
                vao.transform(out, mode=moderngl.POINTS, vertices=packed.shape[0])
                check_gl_error(ctx, f"while {what} (transform feedback)")
            values = np.frombuffer(out.read(), dtype=np.float32).reshape(-1, 4)
            values = values[:, : self.channels].copy()
        check_gl_error(ctx, f"while releasing the GL objects of {what}")
        return values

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

    def __enter__(self) -> GLCubeMap:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class FragmentPass:
    """Cube-map lookups by the fragment path, prepared: direction textures and framebuffers.

    Made by :meth:`GLCubeMap.fragment_pass`; draws with its ``filter``.  The directions are
    split into passes of at most 4096 x 4096; each pass has a float32 RGBA direction texture
    (uploaded on creation) and a float32 RGBA renderbuffer of the same size to draw into.
    :meth:`draw` draws every pass and waits for GL (``ctx.finish``), :meth:`read` reads the
    values back, :meth:`run` does both.  Use it as a context manager or call :meth:`release`
    (it does not release the cube map).
    """

    def __init__(self, cube: GLCubeMap, packed: np.ndarray, filter: str):
        import moderngl

        self.cube, self.ctx, self.filter = cube, cube.ctx, filter
        self.count = packed.shape[0]
        self._passes: list[tuple[int, int, object, object, object]] = []
        side = _pass_side(self.ctx)
        chunk = side * side
        what = f"cube-map lookups at {self.count} directions"
        _unbind_released_framebuffer(self.ctx)
        try:
            for start in range(0, self.count, chunk):
                block = packed[start : start + chunk]
                width, height = _pass_shape(block.shape[0], side)
                data = np.zeros((width * height, 4), dtype=np.float32)
                data[: block.shape[0]] = block
                tex = self.ctx.texture((width, height), 4, data, dtype="f4")
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
                rbo = self.ctx.renderbuffer((width, height), 4, dtype="f4")
                fbo = _framebuffer(self.ctx, rbo, what)
                self._passes.append((block.shape[0], width * height, tex, rbo, fbo))
            check_gl_error(self.ctx, f"while uploading the directions of {what}")
        except BaseException:
            self.release()
            raise
        self._what = what

    def draw(self) -> None:
        """Draw every pass and wait until GL has finished (``ctx.finish``)."""
        import moderngl

        vao = self.cube._fragment_vao()
        self.cube._set_filter(self.filter)
        for _, _, tex, _, fbo in self._passes:
            self.cube._texture.use(0)
            tex.use(1)
            with _drawing_into(self.ctx, fbo):
                vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.finish()
        check_gl_error(self.ctx, f"while drawing {self._what}")

    def read(self) -> np.ndarray:
        """The values drawn, float32 ``[n, C]``."""
        channels = self.cube.channels
        out = np.empty((self.count, channels), dtype=np.float32)
        start = 0
        for count, cells, _, _, fbo in self._passes:
            raw = fbo.read(components=channels, dtype="f4")
            out[start : start + count] = np.frombuffer(raw, np.float32).reshape(cells, -1)[:count]
            start += count
        check_gl_error(self.ctx, f"while reading back {self._what}")
        return out

    def run(self) -> np.ndarray:
        """:meth:`draw` then :meth:`read`: float32 ``[n, C]``."""
        self.draw()
        return self.read()

    def release(self) -> None:
        """Release the direction textures, renderbuffers and framebuffers (idempotent)."""
        for _, _, tex, rbo, fbo in self._passes:
            fbo.release()  # Framebuffer.release does not release its attachments
            rbo.release()
            tex.release()
        self._passes.clear()

    def __enter__(self) -> FragmentPass:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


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

    from .. import envmap as _envmap
    from .framebuffer import fragment_pass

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
