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

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_resolution
from ._gl import (
    GL_COLOR_ATTACHMENT0,
    GL_FRAMEBUFFER,
    GL_TEXTURE0,
    GL_TEXTURE_2D,
    GL_TEXTURE_CUBE_MAP,
    GL_TEXTURE_CUBE_MAP_POSITIVE_X,
    INT,
    UINT,
    Releasable,
    _check_context,
    _cube_bindings_kept,
    _float32_depth,
    _framebuffer,
    _gl,
    _is_live,
    _unbind_released_framebuffer,
    framebuffer_status,
)
from .context import GLError, check_gl_error

if TYPE_CHECKING:
    import moderngl

__all__ = ["RenderTarget", "check_no_feedback", "framebuffer_status"]

_FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def _attach_colour(fbo: moderngl.Framebuffer, target: int, glo: int, level: int) -> None:
    """Attach texture ``glo`` (texture target ``target``, mip ``level``) as colour 0 of
    ``fbo`` (``glFramebufferTexture2D``, with ``fbo`` bound briefly)."""
    ctx = fbo.ctx
    _unbind_released_framebuffer(ctx)
    previous = ctx.fbo
    fbo.use()
    try:
        _gl("glFramebufferTexture2D", None, UINT, UINT, UINT, UINT, INT)(
            GL_FRAMEBUFFER, GL_COLOR_ATTACHMENT0, target, glo, level
        )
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


class RenderTarget(Releasable):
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
            self._depth = _float32_depth(ctx, (w, h), f"a {dims} render target")
            self._objects.append(self._depth)
            self.fbo = _framebuffer(
                ctx, f"a {dims} float32 render target", [self.texture], self._depth
            )
            self._objects.append(self.fbo)
            self.fbo.viewport = (0, 0, w, h)
            self.attached = f"its own RGBA32F 2D texture ({dims})"
            self.attached_texture = self.texture
            self._attachment_args = (self.texture.glo, GL_TEXTURE_2D, 0)
            self._check_complete()
            check_gl_error(ctx, f"while creating a {dims} render target")
        except BaseException:
            self.release()
            raise

    # ---------------------------------------------------------------------------------------

    def _check_live(self) -> None:
        if not _is_live(getattr(self, "fbo", None)):
            raise ValueError("this RenderTarget has been released")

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
            _attach_colour(colour_only, target, glo, level)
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
        target = GL_TEXTURE_CUBE_MAP_POSITIVE_X + int(face)
        self._attachment_args = (cube.glo, target, int(level))
        _attach_colour(self.fbo, target, cube.glo, int(level))
        self.attached = (
            f"face {_FACE_NAMES[face]} (level {level}, {side}x{side}) of cube texture {cube.glo}"
        )
        check_gl_error(self.ctx, f"while attaching {self.attached}")
        self._check_complete()
        self.attached_texture = cube

    def attach_own_texture(self) -> None:
        """Make the target's own 2D texture colour attachment 0 again."""
        self._check_live()
        self._attachment_args = (self.texture.glo, GL_TEXTURE_2D, 0)
        _attach_colour(self.fbo, GL_TEXTURE_2D, self.texture.glo, 0)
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
        self.fbo.use()  # GL_FRAMEBUFFER: the read framebuffer too
        try:
            with _cube_bindings_kept((0,)):
                _gl("glActiveTexture", None, UINT)(GL_TEXTURE0)
                _gl("glBindTexture", None, UINT, UINT)(GL_TEXTURE_CUBE_MAP, cube.glo)
                _gl("glReadBuffer", None, UINT)(GL_COLOR_ATTACHMENT0)
                _gl("glCopyTexSubImage2D", None, UINT, INT, INT, INT, INT, INT, INT, INT)(
                    GL_TEXTURE_CUBE_MAP_POSITIVE_X + int(face), int(level), 0, 0, 0, 0, side, side
                )
        finally:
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
