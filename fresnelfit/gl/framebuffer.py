"""Render targets: framebuffer objects with float32 colour textures and a float32 depth buffer.

The lecture's render-to-texture methods need a framebuffer whose colour attachment is a
texture, a 2D one or one face of a cube map, so that what is drawn can be sampled afterwards
without leaving the GPU.  :class:`RenderTarget` is such a framebuffer:

* colour attachment 0 is a float32 RGBA texture: by default its own ``N x N`` 2D texture;
  :meth:`RenderTarget.attach_cube_face` attaches one face (and mip level) of a cube texture
  instead.  moderngl cannot attach a cube face itself, so this calls ``glFramebufferTexture2D``
  with ``GL_TEXTURE_CUBE_MAP_POSITIVE_X + face`` and the texture's GL name (``glo``) on
  moderngl's current context;
* a ``GL_DEPTH_COMPONENT32F`` depth renderbuffer (moderngl's own is 24-bit fixed point);
* a completeness check (``glCheckFramebufferStatus``) after every change of attachment: an
  incomplete framebuffer raises :class:`~fresnelfit.gl.context.GLError` naming the GL status and
  the attachment at fault (each attachment is tried alone in a scratch framebuffer to find it).

:meth:`RenderTarget.copy_to_cube_face` is the lecture's other method: after drawing into the
target's own 2D texture, ``glCopyTexSubImage2D`` copies the image into a cube face on the GPU.

A draw that samples the texture it renders into is a feedback loop (undefined results in GL):
:func:`check_no_feedback` raises ``ValueError`` before such a draw.

Rows: GL's window row 0 is the bottom of the viewport and is written to texture row 0, which is
``t = 0``.  fresnelfit's textures store row 0 at ``t = 0`` too (``shaders/cubemap.glsl``), so
render passes that draw into textures set up their matrices so that window row ``i`` is texel
row ``i`` (see :mod:`fresnelfit.gl.render`), and read back with no flip.

Every method checks ``ctx.error`` before and after its GL work, rebinds the framebuffer and the
texture bindings it found, and :meth:`RenderTarget.release` releases what the target made.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_resolution
from .context import GLError, check_gl_error
from .envmap import _unbind_released_framebuffer
from .fresnel import _check_context, _is_live
from .raster import _GL_FRAMEBUFFER_STATUS, _gl

if TYPE_CHECKING:
    import moderngl

__all__ = ["RenderTarget", "check_no_feedback", "framebuffer_status"]

_GL_FRAMEBUFFER = 0x8D40
_GL_COLOR_ATTACHMENT0 = 0x8CE0
_GL_TEXTURE_2D = 0x0DE1
_GL_TEXTURE_CUBE_MAP = 0x8513
_GL_TEXTURE_CUBE_MAP_POSITIVE_X = 0x8515
_GL_TEXTURE_BINDING_CUBE_MAP = 0x8514
_GL_ACTIVE_TEXTURE = 0x84E0
_GL_TEXTURE0 = 0x84C0
_GL_RENDERBUFFER = 0x8D41
_GL_DEPTH_COMPONENT32F = 0x8CAC
_GL_FRAMEBUFFER_COMPLETE = 0x8CD5
_FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")

_u, _i = ctypes.c_uint, ctypes.c_int


def _status_name(status: int) -> str:
    return _GL_FRAMEBUFFER_STATUS.get(status, f"status 0x{status:04X}")


def framebuffer_status(fbo: moderngl.Framebuffer) -> str:
    """``glCheckFramebufferStatus`` of ``fbo`` as its GL name (``"GL_FRAMEBUFFER_COMPLETE"``,
    ...); the framebuffer binding is restored."""
    ctx = fbo.ctx
    _unbind_released_framebuffer(ctx)
    previous = ctx.fbo
    fbo.use()
    try:
        return _status_name(int(_gl("glCheckFramebufferStatus", _u, _u)(_GL_FRAMEBUFFER)))
    finally:
        previous.use()


def check_no_feedback(target_texture, sampled: Iterable, what: str) -> None:
    """``ValueError`` if ``target_texture`` (the texture a draw renders into) is among the
    ``sampled`` textures (those its shader reads): a feedback loop, undefined in GL.  Textures
    are compared by GL name (``glo``), so two Python wrappers of one texture are caught too."""
    target = getattr(target_texture, "glo", None)
    for tex in sampled:
        if tex is not None and target is not None and getattr(tex, "glo", None) == target:
            raise ValueError(
                f"feedback loop: {what} would sample the texture it renders into (GL texture "
                f"{target}); render into another texture, or shade with a copy of this one"
            )


class RenderTarget:
    """A framebuffer: a float32 RGBA colour texture and a float32 depth renderbuffer.

    **Arguments:** ``ctx``: a context from :func:`fresnelfit.gl.create_context`; ``size``: ``N``
    (an ``N x N`` target, which cube faces need) or ``(H, W)``, at most GL's renderbuffer and
    viewport limits.

    Attributes: ``fbo`` (the ``moderngl.Framebuffer``; bind it with ``ctx.scope`` or
    ``fbo.use()``), ``texture`` (its own 2D colour texture), ``height``, ``width``, ``size``
    (``N``, None if not square), ``attached`` (a description of the colour attachment now in
    place) and ``attached_texture`` (the texture it writes into now: ``texture`` or a cube).
    Use as a context manager or call :meth:`release`.
    """

    def __init__(self, ctx: moderngl.Context, size):
        _check_context(ctx)
        if isinstance(size, int | np.integer) and not isinstance(size, bool):
            size = (int(size), int(size))
        h, w = check_resolution(size)
        info = ctx.info
        limit = min(info["GL_MAX_RENDERBUFFER_SIZE"], *info["GL_MAX_VIEWPORT_DIMS"])
        if max(h, w) > limit:
            raise ValueError(f"size must be at most {limit} texels a side here; got {h}x{w}")
        self.height, self.width = h, w
        self.size = h if h == w else None
        self.ctx = ctx
        self._objects: list = []
        dims = f"{h}x{w}"
        check_gl_error(ctx, "was pending before creating a render target (left by earlier GL work)")
        try:
            _unbind_released_framebuffer(ctx)
            self.texture = ctx.texture((w, h), 4, dtype="f4")
            self._objects.append(self.texture)
            self._depth = ctx.depth_renderbuffer((w, h))
            self._objects.append(self._depth)
            bind = _gl("glBindRenderbuffer", None, _u, _u)
            storage = _gl("glRenderbufferStorage", None, _u, _u, _i, _i)
            bind(_GL_RENDERBUFFER, self._depth.glo)
            storage(_GL_RENDERBUFFER, _GL_DEPTH_COMPONENT32F, w, h)
            bind(_GL_RENDERBUFFER, 0)
            check_gl_error(ctx, f"while allocating a {dims} float32 depth renderbuffer")
            try:
                self.fbo = ctx.framebuffer(
                    color_attachments=[self.texture], depth_attachment=self._depth
                )
            except Exception as err:  # moderngl checks glCheckFramebufferStatus too
                raise GLError(f"a {dims} float32 render target is not usable: {err}") from err
            self._objects.append(self.fbo)
            self.fbo.viewport = (0, 0, w, h)
            self.attached = f"its own RGBA32F 2D texture ({dims})"
            self.attached_texture = self.texture
            self._attachment_args = (self.texture.glo, _GL_TEXTURE_2D, 0)
            self._check_complete()
            check_gl_error(ctx, f"while creating a {dims} render target")
        except BaseException:
            self.release()
            raise

    # ---------------------------------------------------------------------------------------

    def _check_live(self) -> None:
        if not _is_live(getattr(self, "fbo", None)):
            raise ValueError("this RenderTarget has been released")

    def _attach(self, target: int, glo: int, level: int) -> None:
        """Attach ``glo`` (texture target ``target``) as colour 0 with the fbo bound."""
        _unbind_released_framebuffer(self.ctx)
        previous = self.ctx.fbo
        self.fbo.use()
        try:
            _gl("glFramebufferTexture2D", None, _u, _u, _u, _u, _i)(
                _GL_FRAMEBUFFER, _GL_COLOR_ATTACHMENT0, target, glo, level
            )
        finally:
            previous.use()

    def _check_complete(self) -> None:
        status = framebuffer_status(self.fbo)
        if status == "GL_FRAMEBUFFER_COMPLETE":
            return
        culprit = self._find_bad_attachment()
        raise GLError(
            f"render target incomplete ({status}): colour 0 is {self.attached}, depth is a "
            f"DEPTH_COMPONENT32F renderbuffer ({self.height}x{self.width}); {culprit}"
        )

    def _find_bad_attachment(self) -> str:
        """Which attachment makes the framebuffer incomplete: each tried alone."""
        ctx = self.ctx
        probes = []
        try:
            colour_only = ctx.framebuffer(color_attachments=[self.texture])
            probes.append(colour_only)
            depth_only = ctx.framebuffer(depth_attachment=self._depth)
            probes.append(depth_only)
        except Exception as err:
            return f"(and a scratch framebuffer to find the attachment at fault failed: {err})"
        try:
            # The scratch colour framebuffer gets the same colour attachment as ours.
            glo, target, level = self._attachment_args
            _unbind_released_framebuffer(ctx)
            previous = ctx.fbo
            colour_only.use()
            _gl("glFramebufferTexture2D", None, _u, _u, _u, _u, _i)(
                _GL_FRAMEBUFFER, _GL_COLOR_ATTACHMENT0, target, glo, level
            )
            previous.use()
            bad = [
                name
                for name, fbo in (("colour 0", colour_only), ("depth", depth_only))
                if framebuffer_status(fbo) != "GL_FRAMEBUFFER_COMPLETE"
            ]
        finally:
            for fbo in probes:
                fbo.release()
        if not bad:
            return "each attachment alone is complete: their sizes or formats do not match"
        return "the attachment at fault: " + " and ".join(bad)

    def _check_face(self, cube, face, level) -> int:
        """Check ``face`` (0..5), ``level`` (>= 0) and that face at that level of the live
        ``cube`` is this target's size; return its side."""
        self._check_live()
        if isinstance(face, bool) or not isinstance(face, int | np.integer) or not 0 <= face < 6:
            raise ValueError(f"face must be an int from 0 to 5 (GL face order); got {face!r}")
        if isinstance(level, bool) or not isinstance(level, int | np.integer) or level < 0:
            raise ValueError(f"level must be a non-negative int (a mip level); got {level!r}")
        if not _is_live(cube):
            raise ValueError("cube has been released")
        side = max(1, cube.size[0] >> int(level))
        if (side, side) != (self.height, self.width):
            raise ValueError(
                f"cube face at level {level} is {side}x{side}; the render target is "
                f"{self.height}x{self.width} (its depth buffer must match)"
            )
        return side

    def attach_cube_face(self, cube: moderngl.TextureCube, face: int, level: int = 0) -> None:
        """Make face ``face`` (0..5, GL order +X, -X, +Y, -Y, +Z, -Z) at mip ``level`` of the
        float cube texture ``cube`` colour attachment 0 (``glFramebufferTexture2D``), and
        check the framebuffer complete (:class:`GLError` naming the status and the attachment
        otherwise).  The face at that level must be ``N x N``."""
        side = self._check_face(cube, face, level)
        check_gl_error(
            self.ctx, "was pending before attaching a cube face (left by earlier GL work)"
        )
        target = _GL_TEXTURE_CUBE_MAP_POSITIVE_X + int(face)
        self._attachment_args = (cube.glo, target, int(level))
        self._attach(target, cube.glo, int(level))
        self.attached = (
            f"face {_FACE_NAMES[face]} (level {level}, {side}x{side}) of cube texture {cube.glo}"
        )
        check_gl_error(self.ctx, f"while attaching {self.attached}")
        self._check_complete()
        self.attached_texture = cube

    def attach_own_texture(self) -> None:
        """Make the target's own 2D texture colour attachment 0 again."""
        self._check_live()
        self._attachment_args = (self.texture.glo, _GL_TEXTURE_2D, 0)
        self._attach(_GL_TEXTURE_2D, self.texture.glo, 0)
        self.attached = f"its own RGBA32F 2D texture ({self.height}x{self.width})"
        self.attached_texture = self.texture
        check_gl_error(self.ctx, "while re-attaching a render target's own texture")
        self._check_complete()

    def copy_to_cube_face(self, cube: moderngl.TextureCube, face: int, level: int = 0) -> None:
        """Copy the target's colour image into face ``face`` at mip ``level`` of ``cube`` on the
        GPU (``glCopyTexSubImage2D`` from this framebuffer's colour attachment 0; the lecture's
        copy-to-texture method).  The face at that level must be ``N x N``."""
        side = self._check_face(cube, face, level)
        ctx = self.ctx
        check_gl_error(ctx, "was pending before copying to a cube face (left by earlier GL work)")
        _unbind_released_framebuffer(ctx)
        previous = ctx.fbo
        active = (ctypes.c_int * 1)()
        bound = (ctypes.c_int * 1)()
        get = _gl("glGetIntegerv", None, _u, ctypes.POINTER(ctypes.c_int))
        get(_GL_ACTIVE_TEXTURE, active)
        self.fbo.use()  # GL_FRAMEBUFFER: the read framebuffer too
        try:
            _gl("glActiveTexture", None, _u)(_GL_TEXTURE0)
            get(_GL_TEXTURE_BINDING_CUBE_MAP, bound)
            _gl("glBindTexture", None, _u, _u)(_GL_TEXTURE_CUBE_MAP, cube.glo)
            _gl("glReadBuffer", None, _u)(_GL_COLOR_ATTACHMENT0)
            _gl("glCopyTexSubImage2D", None, _u, _i, _i, _i, _i, _i, _i, _i)(
                _GL_TEXTURE_CUBE_MAP_POSITIVE_X + int(face), int(level), 0, 0, 0, 0, side, side
            )
            _gl("glBindTexture", None, _u, _u)(_GL_TEXTURE_CUBE_MAP, bound[0])
        finally:
            _gl("glActiveTexture", None, _u)(active[0])
            previous.use()
        check_gl_error(ctx, f"while copying a {side}x{side} image into cube face {face}")

    def read(self, components: int = 4) -> np.ndarray:
        """The colour attachment as float32 ``[H, W, components]``, row 0 = texel row 0 (GL's
        window row 0, no flip)."""
        self._check_live()
        h, w = self.height, self.width
        raw = self.fbo.read(components=components, attachment=0, dtype="f4")
        check_gl_error(self.ctx, f"while reading back a {h}x{w} render target")
        return np.frombuffer(raw, np.float32).reshape(h, w, components).copy()

    # ---------------------------------------------------------------------------------------

    def release(self) -> None:
        """Release the framebuffer, its texture and depth buffer (idempotent)."""
        fbo = getattr(self, "fbo", None)
        if fbo is not None and _is_live(fbo) and self.ctx.fbo is fbo:
            self.ctx.detect_framebuffer(0).use()
        while self._objects:
            obj = self._objects.pop()
            if _is_live(obj):
                obj.release()

    def __enter__(self) -> RenderTarget:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


# --------------------------------------------------------------------------------------------
# One fragment per element

_FIRST_INPUT_UNIT = 4  # units 0..3 are left to the caller's textures


def fragment_pass(ctx: moderngl.Context, fragment_shader: str, inputs, what: str, setup=None):
    """Run ``fragment_shader`` once per element and read back what it writes.

    **Arguments:** ``fragment_shader``: a complete fragment shader that reads its element's
    inputs with ``texelFetch(input<j>, ivec2(gl_FragCoord.xy), 0)`` (``uniform sampler2D
    input0, input1, ...``) and writes ``out vec4``; ``inputs``: float32 ``[n, 4]`` arrays, one
    texel per element; ``setup(program)``: sets the caller's uniforms and textures (units 0 to
    3) before the draw.

    **Returns:** float32 ``[n, 4]``.  The elements are laid out in rows of at most 2048 texels
    (the padding repeats element 0, so it holds valid inputs); one full-screen triangle is
    drawn into a float32 framebuffer of that size, with every enable flag off, and read back.
    GL errors raise :class:`GLError` naming ``what``; every object made is released.
    """
    import contextlib

    from .envmap import _VERTEX_FULLSCREEN, _build_program, _drawing_into
    from .shaders import assemble_shader

    n = inputs[0].shape[0]
    width = max(1, min(n, 2048))
    height = max(1, -(-n // width))
    check_gl_error(ctx, f"was pending before {what} (left by earlier GL work)")
    with contextlib.ExitStack() as stack:
        program = _build_program(
            ctx,
            what,
            vertex_shader=assemble_shader(_VERTEX_FULLSCREEN),
            fragment_shader=fragment_shader,
        )
        stack.callback(program.release)
        for j, data in enumerate(inputs):
            packed = np.empty((height * width, 4), np.float32)
            packed[:n] = data
            packed[n:] = data[:1]
            tex = ctx.texture((width, height), 4, packed.tobytes(), dtype="f4")
            stack.callback(tex.release)
            tex.filter = (ctx.NEAREST, ctx.NEAREST)
            if f"input{j}" in program:
                program[f"input{j}"].value = _FIRST_INPUT_UNIT + j
            tex.use(_FIRST_INPUT_UNIT + j)
        target = ctx.texture((width, height), 4, dtype="f4")
        stack.callback(target.release)
        fbo = ctx.framebuffer(color_attachments=[target])
        stack.callback(fbo.release)
        vao = ctx.vertex_array(program, [])
        stack.callback(vao.release)
        if setup is not None:
            setup(program)
        with _drawing_into(ctx, fbo):
            fbo.viewport = (0, 0, width, height)
            vao.render(vertices=3)
            ctx.finish()
        raw = fbo.read(components=4, dtype="f4")
        check_gl_error(ctx, f"while {what}")
    return np.frombuffer(raw, np.float32).reshape(-1, 4)[:n].copy()
