"""The ground floor of :mod:`fresnelfit.gl`: the GL plumbing every reference module uses and none
mirrors.  It imports only :mod:`~fresnelfit.gl.context` and :mod:`~fresnelfit.gl.shaders`; every
other module of the layer builds on it.

* context checks: :func:`_check_context` (a live ``moderngl.Context``), :func:`_is_live`;
* GL entry points moderngl does not wrap, found through ``eglGetProcAddress``
  (:func:`_gl_function`, cached by :func:`_gl`), the state queries built on them, and the GL
  enums they take (one set, the values of GL's core-profile headers);
* programs: :func:`_build_program` (:class:`~fresnelfit.gl.context.GLError` with the compiler
  log) and the full-screen triangle :data:`VERTEX_FULLSCREEN`;
* framebuffers: binding (:func:`_unbind_released_framebuffer`, :func:`_bound_framebuffer`,
  :func:`_drawing_into`, the one place draw state is set), creation (:func:`_framebuffer`,
  :func:`_float32_depth`) and :func:`framebuffer_status`;
* the two ways of running a shader once per element: transform feedback
  (:func:`_transform_feedback`, :func:`_capture`) and fragment passes (:class:`ElementPass`,
  :func:`fragment_pass`).

``moderngl`` is imported inside the functions that use it, so importing :mod:`fresnelfit.gl`
needs no GL.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Self

import numpy as np

from .context import GLError, check_gl_error
from .shaders import assemble_shader

if TYPE_CHECKING:
    import moderngl

# --------------------------------------------------------------------------------------------
# GL enums (core profile)

GL_FLOAT = 0x1406
GL_FORMATS = {1: 0x1903, 2: 0x8227, 3: 0x1907, 4: 0x1908}  # RED, RG, RGB, RGBA by channels
GL_TEXTURE_2D = 0x0DE1
GL_TEXTURE_CUBE_MAP = 0x8513
GL_TEXTURE_BINDING_CUBE_MAP = 0x8514
GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515
GL_ACTIVE_TEXTURE = 0x84E0
GL_TEXTURE0 = 0x84C0
GL_FRAMEBUFFER = 0x8D40
GL_COLOR_ATTACHMENT0 = 0x8CE0
GL_RENDERBUFFER = 0x8D41
GL_DEPTH_COMPONENT32F = 0x8CAC
GL_DEPTH_FUNC = 0x0B74
GL_LESS = 0x0201
GL_CULL_FACE_MODE = 0x0B45
GL_BACK = 0x0405
GL_FRONT_FACE = 0x0B46
GL_CCW = 0x0901
GL_POLYGON_MODE = 0x0B40
GL_FRONT_AND_BACK = 0x0408
GL_FILL = 0x1B02
GL_POLYGON_OFFSET_FILL = 0x8037
GL_POLYGON_OFFSET_FACTOR = 0x8038
GL_POLYGON_OFFSET_UNITS = 0x2A00
GL_DEPTH_CLAMP = 0x864F
GL_DEPTH_RANGE = 0x0B70
GL_CLIP_DISTANCE0 = 0x3000
#: ``glCheckFramebufferStatus`` results by value.
GL_FRAMEBUFFER_STATUS = {
    0x8CD5: "GL_FRAMEBUFFER_COMPLETE",
    0x8219: "GL_FRAMEBUFFER_UNDEFINED",
    0x8CD6: "GL_FRAMEBUFFER_INCOMPLETE_ATTACHMENT",
    0x8CD7: "GL_FRAMEBUFFER_INCOMPLETE_MISSING_ATTACHMENT",
    0x8CDB: "GL_FRAMEBUFFER_INCOMPLETE_DRAW_BUFFER",
    0x8CDC: "GL_FRAMEBUFFER_INCOMPLETE_READ_BUFFER",
    0x8CDD: "GL_FRAMEBUFFER_UNSUPPORTED",
    0x8D56: "GL_FRAMEBUFFER_INCOMPLETE_MULTISAMPLE",
    0x8DA8: "GL_FRAMEBUFFER_INCOMPLETE_LAYER_TARGETS",
}

UINT, INT = ctypes.c_uint, ctypes.c_int  # GLenum, GLuint; GLint, GLsizei

# --------------------------------------------------------------------------------------------
# Context checks


def _check_context(ctx) -> None:
    """``TypeError`` unless ``ctx`` is a ``moderngl.Context``; ``ValueError`` if released."""
    import moderngl

    if not isinstance(ctx, moderngl.Context):
        raise TypeError(
            "ctx must be a moderngl.Context (from fresnelfit.gl.create_context()); "
            f"got {type(ctx).__name__}"
        )
    if isinstance(ctx.mglo, moderngl.InvalidObject):
        raise ValueError("ctx has been released")


def _is_live(obj) -> bool:
    """Whether ``obj`` (a moderngl object or None) exists and has not been released."""
    import moderngl

    return obj is not None and not isinstance(obj.mglo, moderngl.InvalidObject)


class Releasable:
    """``with`` support for the layer's objects that own GL objects: leaving the block calls
    their ``release()``."""

    def release(self) -> None:  # pragma: no cover - every subclass has its own
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


# --------------------------------------------------------------------------------------------
# GL entry points and state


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


@functools.cache
def _gl(name: str, restype, *argtypes):
    """A cached GL entry point (looked up once per process through ``eglGetProcAddress``)."""
    return _gl_function(name, restype, *argtypes)


def _get_ints(pname: int, count: int = 1) -> list[int]:
    out = (ctypes.c_int * 4)()
    _gl("glGetIntegerv", None, UINT, ctypes.POINTER(ctypes.c_int))(pname, out)
    return list(out[:count])


def _get_floats(pname: int, count: int) -> list[float]:
    out = (ctypes.c_float * 4)()
    _gl("glGetFloatv", None, UINT, ctypes.POINTER(ctypes.c_float))(pname, out)
    return list(out[:count])


def _is_enabled(cap: int) -> bool:
    return bool(_gl("glIsEnabled", ctypes.c_ubyte, UINT)(cap))


def _set_enabled(cap: int, on: bool) -> None:
    _gl("glEnable" if on else "glDisable", None, UINT)(cap)


def _fixed_state() -> dict:
    """The GL settings :func:`_drawing_into` sets for depth-tested draws, as they are now."""
    return {
        "depth_func": _get_ints(GL_DEPTH_FUNC)[0],
        "cull_face": _get_ints(GL_CULL_FACE_MODE)[0],
        "front_face": _get_ints(GL_FRONT_FACE)[0],
        "polygon_mode": _get_ints(GL_POLYGON_MODE, 2)[0],
        "polygon_offset_fill": _is_enabled(GL_POLYGON_OFFSET_FILL),
        "polygon_offset": _get_floats(GL_POLYGON_OFFSET_FACTOR, 1)
        + _get_floats(GL_POLYGON_OFFSET_UNITS, 1),
        "depth_clamp": _is_enabled(GL_DEPTH_CLAMP),
        "depth_range": _get_floats(GL_DEPTH_RANGE, 2),
    }


def _apply_state(state: dict) -> None:
    _gl("glDepthFunc", None, UINT)(state["depth_func"])
    _gl("glCullFace", None, UINT)(state["cull_face"])
    _gl("glFrontFace", None, UINT)(state["front_face"])
    _gl("glPolygonMode", None, UINT, UINT)(GL_FRONT_AND_BACK, state["polygon_mode"])
    _set_enabled(GL_POLYGON_OFFSET_FILL, state["polygon_offset_fill"])
    # (llvmpipe applies a non-zero offset even with GL_POLYGON_OFFSET_FILL disabled)
    _gl("glPolygonOffset", None, ctypes.c_float, ctypes.c_float)(*state["polygon_offset"])
    _set_enabled(GL_DEPTH_CLAMP, state["depth_clamp"])
    _gl("glDepthRange", None, ctypes.c_double, ctypes.c_double)(*state["depth_range"])


# What fresnelfit.raster assumes: GL_LESS, back faces culled (when culling is on) with
# counter-clockwise front faces, filled polygons, no polygon offset or depth clamp, depth (0, 1).
_DRAW_STATE = {
    "depth_func": GL_LESS,
    "cull_face": GL_BACK,
    "front_face": GL_CCW,
    "polygon_mode": GL_FILL,
    "polygon_offset_fill": False,
    "polygon_offset": [0.0, 0.0],
    "depth_clamp": False,
    "depth_range": [0.0, 1.0],
}


@contextlib.contextmanager
def _state_kept(state: dict) -> Iterator[None]:
    """Apply ``state`` (as :func:`_fixed_state` returns) for the block, then restore."""
    old = _fixed_state()
    _apply_state(state)
    try:
        yield
    finally:
        _apply_state(old)


@contextlib.contextmanager
def _cube_bindings_kept(units: Sequence[int] = (0, 1)) -> Iterator[None]:
    """Restore the active texture unit and the cube-map bindings of ``units`` on exit."""
    active = _get_ints(GL_ACTIVE_TEXTURE)[0]
    select = _gl("glActiveTexture", None, UINT)
    bind = _gl("glBindTexture", None, UINT, UINT)
    bound = []
    for unit in units:
        select(GL_TEXTURE0 + unit)
        bound.append(_get_ints(GL_TEXTURE_BINDING_CUBE_MAP)[0])
    select(active)
    try:
        yield
    finally:
        for unit, glo in zip(units, bound, strict=True):
            select(GL_TEXTURE0 + unit)
            bind(GL_TEXTURE_CUBE_MAP, glo)
        select(active)


# --------------------------------------------------------------------------------------------
# Programs

#: One triangle covering the viewport, (-1, -1), (3, -1), (-1, 3): the vertex shader of every
#: full-screen pass (draw 3 vertices from a vertex array with no buffers).
VERTEX_FULLSCREEN = """
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
"""


def _build_program(ctx: moderngl.Context, what: str, **shaders) -> moderngl.Program:
    """``ctx.program(**shaders)``; :class:`GLError` naming ``what`` with the compiler log."""
    try:
        return ctx.program(**shaders)
    except Exception as err:  # moderngl.Error carries the compiler log
        raise GLError(f"cannot build the shader for {what}: {err}") from err


# --------------------------------------------------------------------------------------------
# Framebuffers


def _unbind_released_framebuffer(ctx: moderngl.Context) -> None:
    """Bind framebuffer 0 if the bound one has been released (or none was bound).

    moderngl rebinds the bound framebuffer after creating one and at the end of a scope; a
    released one makes that raise GL_INVALID_OPERATION.
    """
    if not _is_live(ctx.fbo):
        ctx.detect_framebuffer(0).use()


@contextlib.contextmanager
def _bound_framebuffer(ctx: moderngl.Context) -> Iterator[None]:
    """Bind a fresh 1x1 framebuffer for the duration of the block, then unbind and release it.

    A standalone context has no default framebuffer, and draws (transform feedback included)
    fail with GL_INVALID_FRAMEBUFFER_OPERATION without one.  On exit the previously bound
    framebuffer is bound again if it is still alive, framebuffer 0 otherwise, *before* ours is
    released: moderngl remembers the bound framebuffer and rebinds it after creating another
    one, so a deleted one left bound makes the next ``ctx.framebuffer()`` raise
    GL_INVALID_OPERATION (for the same reason a released framebuffer found bound on entry is
    replaced by framebuffer 0 first).
    """
    restore = ctx.fbo
    if not _is_live(restore):  # none bound yet, or a released one: bind 0 before creating ours
        restore = ctx.detect_framebuffer(0)
        restore.use()
    with contextlib.ExitStack() as stack:
        rbo = ctx.renderbuffer((1, 1))
        stack.callback(rbo.release)  # Framebuffer.release does not release its attachments
        fbo = ctx.framebuffer(color_attachments=[rbo])
        stack.callback(fbo.release)
        stack.callback(restore.use)  # runs first
        fbo.use()
        yield


@contextlib.contextmanager
def _drawing_into(
    ctx: moderngl.Context,
    fbo: moderngl.Framebuffer,
    *,
    depth_test: bool = False,
    cull_backfaces: bool = False,
) -> Iterator[None]:
    """Bind ``fbo`` for a draw with every enable flag off but the depth test (``depth_test``)
    and back-face culling (``cull_backfaces``); restore the flags and the binding afterwards.

    With either, the rest of the state :mod:`fresnelfit.raster` assumes is set too and restored
    afterwards: ``GL_LESS``, ``GL_BACK`` culled with ``GL_CCW`` front faces, filled polygons,
    no polygon offset (disabled, factor and units 0), no depth clamp, depth range (0, 1).
    moderngl's scope restores the framebuffer bound before it; a released one left bound would
    make that fail, so it is replaced by framebuffer 0 first (see :func:`_bound_framebuffer`).
    """
    import moderngl

    _unbind_released_framebuffer(ctx)
    flags = moderngl.NOTHING
    if depth_test:
        flags |= moderngl.DEPTH_TEST
    if cull_backfaces:
        flags |= moderngl.CULL_FACE
    state = _state_kept(_DRAW_STATE) if flags != moderngl.NOTHING else contextlib.nullcontext()
    scope = ctx.scope(fbo, enable_only=flags)
    try:
        with scope, state:
            yield
    finally:
        scope.release()


def framebuffer_status(fbo: moderngl.Framebuffer) -> str:
    """``glCheckFramebufferStatus`` of ``fbo`` as its GL name (``"GL_FRAMEBUFFER_COMPLETE"``,
    ...); ``fbo`` is bound briefly and the previous binding restored."""
    ctx = fbo.ctx
    _unbind_released_framebuffer(ctx)
    previous = ctx.fbo
    fbo.use()
    try:
        status = int(_gl("glCheckFramebufferStatus", UINT, UINT)(GL_FRAMEBUFFER))
    finally:
        previous.use()
    return GL_FRAMEBUFFER_STATUS.get(status, f"status 0x{status:04X}")


def _framebuffer(
    ctx: moderngl.Context, what: str, colour: Sequence, depth=None
) -> moderngl.Framebuffer:
    """``ctx.framebuffer`` on the ``colour`` attachments (and ``depth``); :class:`GLError`
    naming ``what`` if GL finds it incomplete (moderngl checks ``glCheckFramebufferStatus``)."""
    try:
        return ctx.framebuffer(color_attachments=list(colour), depth_attachment=depth)
    except Exception as err:
        raise GLError(f"the framebuffer for {what} is not usable: {err}") from err


def _float32_depth(ctx: moderngl.Context, size: tuple[int, int], what: str):
    """A ``GL_DEPTH_COMPONENT32F`` renderbuffer of ``size`` ``(W, H)``: moderngl's own depth
    renderbuffer is 24-bit fixed point, so its storage is re-specified."""
    depth = ctx.depth_renderbuffer(size)
    try:
        bind = _gl("glBindRenderbuffer", None, UINT, UINT)
        bind(GL_RENDERBUFFER, depth.glo)
        _gl("glRenderbufferStorage", None, UINT, UINT, INT, INT)(
            GL_RENDERBUFFER, GL_DEPTH_COMPONENT32F, *size
        )
        bind(GL_RENDERBUFFER, 0)
        check_gl_error(ctx, f"while allocating the float32 depth renderbuffer of {what}")
    except BaseException:
        depth.release()
        raise
    return depth


# --------------------------------------------------------------------------------------------
# Transform feedback: one point per element, the vertex shader's out_value captured


def _capture(
    ctx: moderngl.Context,
    program: moderngl.Program,
    data: np.ndarray,
    content: tuple[str, ...],
    components: int,
    what: str,
) -> np.ndarray:
    """Run ``program``'s vertex shader once per row of ``data`` and capture its ``out_value``.

    **Arguments:** ``program``: built with ``varyings=["out_value"]``; ``data``: float32 rows,
    laid out for the vertex buffer ``content`` (moderngl's format then attribute names, e.g.
    ``("4f", "in_direction_lod")``); ``components``: floats per ``out_value`` (1 to 4).  The
    caller checks for a GL error left pending first and binds the textures the shader samples.

    **Returns:** float32 of shape ``(n, components)``.
    """
    import moderngl

    n = data.shape[0]
    with contextlib.ExitStack() as stack:
        vbo = ctx.buffer(np.ascontiguousarray(data, dtype=np.float32).tobytes())
        stack.callback(vbo.release)
        vao = ctx.vertex_array(program, [(vbo, *content)])
        stack.callback(vao.release)
        out = ctx.buffer(reserve=n * components * 4)
        stack.callback(out.release)
        with _bound_framebuffer(ctx):
            vao.transform(out, mode=moderngl.POINTS, vertices=n)
            check_gl_error(ctx, f"while {what}")
        values = np.frombuffer(out.read(), dtype=np.float32).reshape(n, components).copy()
    check_gl_error(ctx, f"while releasing the GL objects of {what}")
    return values


def _transform_feedback(
    ctx: moderngl.Context,
    vertex_shader: str,
    names: Sequence[str],
    data: np.ndarray,
    components: int,
    what: str,
) -> np.ndarray:
    """Build ``vertex_shader`` and :func:`_capture` its ``out_value`` once per row of ``data``.

    **Arguments:** ``data``: float32 of shape ``(n, len(names))``, column ``j`` feeding the
    attribute ``in_<names[j]>`` (a float); ``components``: floats per ``out_value`` (1 to 4).

    **Returns:** float32 of shape ``(n, components)``.
    """
    check_gl_error(ctx, f"was pending before {what} (left by earlier GL work on this context)")
    program = _build_program(ctx, what, vertex_shader=vertex_shader, varyings=["out_value"])
    try:
        content = (" ".join(["1f"] * len(names)), *(f"in_{name}" for name in names))
        return _capture(ctx, program, data, content, components, what)
    finally:
        program.release()


# --------------------------------------------------------------------------------------------
# Fragment passes: one fragment per element

_FIRST_INPUT_UNIT = 4  # texture units 0..3 are left to the caller's textures
# The largest side of one pass (elements per draw: its square, 16.7 M); more elements are
# drawn in several passes.  Bounded by GL's texture, renderbuffer and viewport limits too.
_MAX_PASS_SIDE = 4096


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
    """(width, height) of a pass for ``count`` elements: about square, holding them all."""
    width = min(max(1, math.isqrt(count - 1) + 1), max_side)
    return width, -(-count // width)


class ElementPass(Releasable):
    """A fragment shader's inputs uploaded for one fragment per element, and its targets.

    **Arguments:** ``ctx``; ``inputs``: float32 ``[n, 4]`` arrays, one texel per element each;
    ``what``: the work, for error messages.  Input ``j`` is a float32 RGBA texture on texture
    unit ``4 + j`` (units 0 to 3 are the caller's), which the shader reads as
    ``texelFetch(input<j>, ivec2(gl_FragCoord.xy), 0)`` (``uniform sampler2D input0, ...``).
    The elements are split into passes of at most 4096 x 4096 (or GL's limits), each laid out
    about square in C order, padded with its first element (so padding holds valid inputs), drawn
    into a float32 RGBA renderbuffer of the same size.

    :meth:`draw` draws every pass (one full-screen triangle each, every enable flag off) and
    waits for GL (``ctx.finish``); :meth:`read` reads the values back; use it as a context
    manager or call :meth:`release`.
    """

    def __init__(self, ctx: moderngl.Context, inputs: Sequence[np.ndarray], what: str):
        self.ctx, self.what = ctx, what
        self.count, self.inputs = inputs[0].shape[0], len(inputs)
        self._passes: list[tuple[int, int, list, moderngl.Framebuffer]] = []
        self._objects: list = []  # released in reverse order
        side = _pass_side(ctx)
        chunk = side * side
        _unbind_released_framebuffer(ctx)  # moderngl rebinds the bound one after creating ours
        try:
            for start in range(0, self.count, chunk):
                count = min(chunk, self.count - start)
                shape = _pass_shape(count, side)
                textures = [self._input(data[start : start + count], shape) for data in inputs]
                rbo = ctx.renderbuffer(shape, 4, dtype="f4")
                self._objects.append(rbo)
                fbo = _framebuffer(ctx, f"{what} (float32 RGBA)", [rbo])
                self._objects.append(fbo)
                fbo.viewport = (0, 0, *shape)
                self._passes.append((count, shape[0] * shape[1], textures, fbo))
            check_gl_error(ctx, f"while uploading the inputs for {what}")
        except BaseException:
            self.release()
            raise

    def _input(self, block: np.ndarray, shape: tuple[int, int]) -> moderngl.Texture:
        """``block`` as a float32 RGBA texture of ``shape`` (W, H), padded with its first row."""
        import moderngl

        packed = np.empty((shape[0] * shape[1], 4), np.float32)
        packed[: block.shape[0]] = block
        packed[block.shape[0] :] = block[:1]
        tex = self.ctx.texture(shape, 4, packed, dtype="f4")
        self._objects.append(tex)
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return tex

    def draw(self, vao: moderngl.VertexArray, setup: Callable | None = None) -> None:
        """Draw every pass with ``vao`` (a program whose vertex shader is
        :data:`VERTEX_FULLSCREEN`, no buffers) and wait for GL; ``setup(program)`` first sets
        the caller's uniforms and textures (units 0 to 3)."""
        import moderngl

        program = vao.program
        for j in range(self.inputs):
            if f"input{j}" in program:
                program[f"input{j}"].value = _FIRST_INPUT_UNIT + j
        if setup is not None:
            setup(program)
        for _, _, textures, fbo in self._passes:
            for j, tex in enumerate(textures):
                tex.use(_FIRST_INPUT_UNIT + j)
            with _drawing_into(self.ctx, fbo):
                vao.render(moderngl.TRIANGLES, vertices=3)
        self.ctx.finish()
        check_gl_error(self.ctx, f"while {self.what}")

    def read(self, components: int = 4) -> np.ndarray:
        """The values drawn, float32 ``[n, components]`` (the first ``components`` channels)."""
        out = np.empty((self.count, components), dtype=np.float32)
        start = 0
        for count, cells, _, fbo in self._passes:
            raw = fbo.read(components=components, dtype="f4")
            out[start : start + count] = np.frombuffer(raw, np.float32).reshape(cells, -1)[:count]
            start += count
        check_gl_error(self.ctx, f"while reading back the results of {self.what}")
        return out

    def release(self) -> None:
        """Release the input textures, renderbuffers and framebuffers (idempotent)."""
        self._passes.clear()
        while self._objects:
            self._objects.pop().release()  # Framebuffer.release keeps its attachments


def fragment_pass(
    ctx: moderngl.Context,
    fragment_shader: str,
    inputs: Sequence[np.ndarray],
    what: str,
    setup: Callable | None = None,
) -> np.ndarray:
    """Run ``fragment_shader`` once per element and read back what it writes.

    **Arguments:** ``fragment_shader``: a complete fragment shader that reads its element's
    inputs with ``texelFetch(input<j>, ivec2(gl_FragCoord.xy), 0)`` and writes ``out vec4``;
    ``inputs``: float32 ``[n, 4]`` arrays (:class:`ElementPass`); ``setup(program)``: sets the
    caller's uniforms and textures (units 0 to 3) before the draw.

    **Returns:** float32 ``[n, 4]``.  GL errors raise :class:`GLError` naming ``what``; every
    object made is released.
    """
    check_gl_error(ctx, f"was pending before {what} (left by earlier GL work)")
    with contextlib.ExitStack() as stack:
        program = _build_program(
            ctx,
            what,
            vertex_shader=assemble_shader(VERTEX_FULLSCREEN),
            fragment_shader=fragment_shader,
        )
        stack.callback(program.release)
        vao = ctx.vertex_array(program, [])
        stack.callback(vao.release)
        job = stack.enter_context(ElementPass(ctx, inputs, what))
        job.draw(vao, setup)
        return job.read()
