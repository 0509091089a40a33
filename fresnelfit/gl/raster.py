"""Triangle meshes rasterized by OpenGL: the GL reference for :mod:`fresnelfit.raster`.

The vertex shader passes the given clip-space positions straight through (``gl_Position =
clip``), so GL sees exactly the vertices :func:`fresnelfit.raster.rasterize` is given, and the
vertex attributes (1 to 4 floats) are interpolated with GLSL's default ``smooth`` qualifier
(perspective-correct), as :func:`fresnelfit.raster.interpolate` does.

    ctx = fresnelfit.gl.create_context()
    coverage, attributes, depth = fresnelfit.gl.raster.render_mesh(
        ctx, clip_positions, faces, normals, (H, W)
    )  # [H, W] bool, [H, W, K] float32, [H, W] float32; row 0 at the top

    with fresnelfit.gl.raster.GLMeshRenderer(ctx, faces, (H, W), channels=3) as r:
        r.upload(clip_positions, normals)  # new vertex data, same faces
        r.draw()                           # clear, draw, ctx.finish()
        image = r.read()                   # GLRaster: coverage, attributes, depth, triangle_id

**What GL draws into.** A framebuffer of size ``W x H`` (viewport ``(0, 0, W, H)``) with three
attachments, each checked complete (``glCheckFramebufferStatus``; :class:`GLError` names the
status otherwise):

* colour 0, float32 RGBA (``GL_RGBA32F``): the interpolated attributes, cleared to 0 (the
  first ``K`` channels are returned; unused channels hold GL's attribute defaults);
* colour 1, 32-bit integer (``GL_R32I``): ``gl_PrimitiveID + 1`` of the triangle that won the
  pixel, cleared to 0, the background marker: ``coverage = id > 0`` and
  ``triangle_id = id - 1`` (the index into ``faces``; -1 for background, as
  :class:`fresnelfit.raster.Fragments`);
* depth, a **float32 depth renderbuffer** (``GL_DEPTH_COMPONENT32F``; moderngl's own depth
  renderbuffer is 24-bit fixed point, so its storage is re-specified), cleared to 1, with the
  depth test ``GL_LESS``: the depth returned is the float32 window depth ``(z_ndc + 1) / 2``
  GL computed (``glDepthRange(0, 1)``), 1 for background, as fresnelfit's rasterizer.

GL's window rows start at the bottom; the images read back with ``glReadPixels`` are flipped
vertically, so that **row 0 is the top of the image (NDC y = +1)**, fresnelfit's convention
(:mod:`fresnelfit.camera`).

**Agreement with fresnelfit.raster.** Both sample at pixel centres, clip to GL's view volume
(fresnelfit clips triangles at the near plane ``z >= -w``, an optional clip distance and guard
planes that leave only ``w > 0``, then tests the viewport and the far plane per pixel, which
is the same set of samples; nothing with ``w <= 0`` is drawn by either) and snap vertices to
1/256 pixel (llvmpipe has 8 subpixel bits), but GL
uses its own fill rule for samples exactly on an edge (top-left on llvmpipe; fresnelfit gives
such a sample to the triangle whose inward edge normal is lexicographically positive) and its
own rounding of the snapped positions and of the edge functions, so tiny differences along
edges are expected: a few pixels whose covering triangle (or, on a silhouette, whose coverage)
differs.  Exact depth ties are broken differently too (GL: the first triangle drawn, i.e. the
lowest face index; fresnelfit: the highest).  Interiors agree to float32 rounding.

Every draw checks ``ctx.error`` before and after its GL work (raising :class:`GLError`), draws
with only the depth test (and, with ``cull_backfaces``, back-face culling: ``GL_BACK`` with
``GL_CCW`` front faces, GL's default, dropping triangles whose corners run clockwise in NDC)
enabled, filled polygons, no polygon offset, no depth clamp and ``glDepthRange(0, 1)``; the
context's previous settings and framebuffer binding are restored afterwards, and every GL object
made is released (:meth:`GLMeshRenderer.release`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .._validate import check_resolution
from ..raster._checks import _check_faces as _raster_faces
from ._gl import (
    Releasable,
    _build_program,
    _check_context,
    _drawing_into,
    _float32_depth,
    _framebuffer,
    _is_live,
    _unbind_released_framebuffer,
    framebuffer_status,
)
from .context import GLError, check_gl_error
from .shaders import assemble_shader

if TYPE_CHECKING:
    import moderngl

__all__ = ["GLMeshRenderer", "GLRaster", "render_mesh"]

_VERTEX = """
// Clip-space positions pass straight through; the attributes are interpolated by GL
// (smooth = perspective-correct, the default qualifier).  A vertex buffer with fewer than 4
// components fills the rest of in_attributes with GL's defaults (0, 0, 1).
in vec4 in_clip;
in vec4 in_attributes;
smooth out vec4 v_attributes;
void main() {
    gl_Position = in_clip;
    v_attributes = in_attributes;
}
"""

_FRAGMENT = """
smooth in vec4 v_attributes;
layout(location = 0) out vec4 out_attributes;
layout(location = 1) out int out_triangle;  // 0 (the clear value) marks the background
void main() {
    out_attributes = v_attributes;
    out_triangle = gl_PrimitiveID + 1;  // the index of the triangle in the draw call, + 1
}
"""


class GLRaster(NamedTuple):
    """What :meth:`GLMeshRenderer.read` returns (``[H, W]`` images, row 0 at the top).

    ``coverage`` bool; ``attributes`` float32 ``[H, W, K]`` (0 for background);
    ``depth`` float32 window depth in [0, 1] (1 for background); ``triangle_id`` int32, the
    index into ``faces`` of the covering triangle, -1 for background.
    """

    coverage: np.ndarray
    attributes: np.ndarray
    depth: np.ndarray
    triangle_id: np.ndarray


# --------------------------------------------------------------------------------------------
# Argument checks


def _check_faces(faces) -> np.ndarray:
    """The JAX rasterizer's check of the faces (:func:`fresnelfit.raster.rasterize`), for any
    vertex index below 2^31 (GL draws from an index buffer), as contiguous uint32."""
    f = _raster_faces(np.asarray(faces), 2**31, "vertices")
    return np.ascontiguousarray(f, dtype=np.uint32)


def _float32_rows(x, name: str, width: int | tuple[int, int]) -> np.ndarray:
    """``x`` as contiguous float32 ``[V, width]`` (``width`` an int or an inclusive range)."""
    a = np.asarray(x)
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be an array of real numbers; got dtype {a.dtype}")
    lo, hi = (width, width) if isinstance(width, int) else width
    if a.ndim != 2 or not lo <= a.shape[1] <= hi:
        want = f"[V, {lo}]" if lo == hi else f"[V, K] with K in {lo}..{hi}"
        raise ValueError(f"{name} must have shape {want}; got {a.shape}")
    with np.errstate(over="ignore"):  # reported below, by name
        out = np.ascontiguousarray(a, dtype=np.float32)
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be finite (and representable in float32)")
    return out


# --------------------------------------------------------------------------------------------
# The renderer


class GLMeshRenderer(Releasable):
    """A triangle list drawn by GL into a ``(H, W)`` float32 framebuffer, redrawable.

    **Arguments:** ``ctx``: a context from :func:`fresnelfit.gl.create_context`; ``faces``:
    integer ``[F, 3]`` vertex indices (uploaded once, as a ``uint32`` index buffer; drawn in
    this order); ``shape``: ``(H, W)``; ``channels``: ``K``, the number of attribute
    floats per vertex, 1 to 4; ``cull_backfaces``: drop triangles whose corners run clockwise
    in NDC (as :func:`fresnelfit.raster.rasterize`).

    :meth:`upload` writes new vertex data (clip positions and attributes; the number of
    vertices may change), :meth:`draw` clears and draws (waiting for GL: ``ctx.finish``),
    :meth:`read` reads the images back (``glReadPixels``, flipped so row 0 is the top) as a
    :class:`GLRaster`; :meth:`render` does all three.  Use it as a context manager or call
    :meth:`release`.  See the module docstring for the framebuffer and the GL state used.
    """

    def __init__(
        self,
        ctx: moderngl.Context,
        faces,
        shape: tuple[int, int],
        *,
        channels: int = 4,
        cull_backfaces: bool = False,
    ):
        _check_context(ctx)
        h, w = check_resolution(shape)
        if isinstance(channels, bool) or not isinstance(channels, int) or not 1 <= channels <= 4:
            raise ValueError(f"channels must be an int from 1 to 4; got {channels!r}")
        f = _check_faces(faces)
        info = ctx.info
        limit = min(info["GL_MAX_RENDERBUFFER_SIZE"], *info["GL_MAX_VIEWPORT_DIMS"])
        if max(h, w) > limit:
            raise ValueError(f"shape must be at most {limit} pixels a side here; got {h}x{w}")
        self.ctx, self.shape, self.channels = ctx, (h, w), channels
        self.cull_backfaces = bool(cull_backfaces)
        self.face_count = f.shape[0]
        self._min_vertices = int(f.max()) + 1
        self.vertex_count = 0
        self._vbo_clip = self._vbo_attr = self._vao = None
        self._objects: list = []  # released in reverse order
        what = f"a {h}x{w} mesh framebuffer"
        check_gl_error(ctx, f"was pending before creating {what} (left by earlier GL work)")
        try:
            self._program = _build_program(
                ctx,
                "mesh rasterization",
                vertex_shader=assemble_shader(_VERTEX),
                fragment_shader=assemble_shader(_FRAGMENT),
            )
            self._objects.append(self._program)
            self._ibo = ctx.buffer(f.tobytes())
            self._objects.append(self._ibo)
            self._fbo = self._framebuffer(what)
            check_gl_error(ctx, f"while creating {what}")
        except BaseException:
            self.release()
            raise

    def _framebuffer(self, what: str) -> moderngl.Framebuffer:
        ctx, (h, w) = self.ctx, self.shape
        _unbind_released_framebuffer(ctx)  # moderngl rebinds the bound one after creating ours
        color = ctx.renderbuffer((w, h), 4, dtype="f4")
        self._objects.append(color)
        ids = ctx.renderbuffer((w, h), 1, dtype="i4")
        self._objects.append(ids)
        depth = _float32_depth(ctx, (w, h), what)
        self._objects.append(depth)
        fbo = _framebuffer(ctx, what, [color, ids], depth)
        self._objects.append(fbo)
        status = framebuffer_status(fbo)
        if status != "GL_FRAMEBUFFER_COMPLETE":
            raise GLError(
                f"the framebuffer for {what} (RGBA32F + R32I colour, DEPTH_COMPONENT32F depth) "
                f"is incomplete: {status}"
            )
        fbo.viewport = (0, 0, w, h)
        return fbo

    # ---------------------------------------------------------------------------------------

    def _check_live(self) -> None:
        if not _is_live(getattr(self, "_fbo", None)):
            raise ValueError("this GLMeshRenderer has been released")

    def upload(self, clip_positions, attributes) -> None:
        """Write new vertex data: ``clip_positions`` real ``[V, 4]`` (before the perspective
        divide) and ``attributes`` real ``[V, K]`` (``K = channels``), rounded to float32 and
        finite; ``V`` must cover every index in ``faces``."""
        self._check_live()
        clip = _float32_rows(clip_positions, "clip_positions", 4)
        attr = _float32_rows(attributes, "attributes", (1, 4))
        v = clip.shape[0]
        if attr.shape != (v, self.channels):
            raise ValueError(
                f"attributes must have shape [V, K] = [{v}, {self.channels}] (V of "
                f"clip_positions, K = channels); got {attr.shape}"
            )
        if v < self._min_vertices:
            raise ValueError(
                f"faces index vertices up to {self._min_vertices - 1}; clip_positions has "
                f"only {v} rows"
            )
        ctx = self.ctx
        check_gl_error(ctx, "was pending before uploading vertices (left by earlier GL work)")
        if v != self.vertex_count:
            self._release_vertex_data()
            self._vbo_clip = ctx.buffer(clip)
            self._vbo_attr = ctx.buffer(attr)
            self._vao = ctx.vertex_array(
                self._program,
                [
                    (self._vbo_clip, "4f", "in_clip"),
                    (self._vbo_attr, f"{self.channels}f", "in_attributes"),
                ],
                index_buffer=self._ibo,
                index_element_size=4,
            )
            self.vertex_count = v
        else:
            self._vbo_clip.write(clip)
            self._vbo_attr.write(attr)
        check_gl_error(ctx, f"while uploading {v} vertices")

    def draw(self) -> None:
        """Clear (attributes 0, triangle 0 = background, depth 1), draw every triangle of
        ``faces`` with the vertices last uploaded, and wait for GL (``ctx.finish``)."""
        import moderngl

        self._check_live()
        if self._vao is None:
            raise ValueError("no vertices uploaded yet: call upload(clip_positions, attributes)")
        ctx = self.ctx
        what = f"drawing {self.face_count} triangles into {self.shape[0]}x{self.shape[1]}"
        check_gl_error(ctx, f"was pending before {what} (left by earlier GL work)")
        with _drawing_into(ctx, self._fbo, depth_test=True, cull_backfaces=self.cull_backfaces):
            self._fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            self._vao.render(moderngl.TRIANGLES, vertices=3 * self.face_count)
            ctx.finish()
        check_gl_error(ctx, f"while {what}")

    def read(self) -> GLRaster:
        """The images last drawn, row 0 at the top: a :class:`GLRaster`."""
        self._check_live()
        h, w = self.shape
        fbo = self._fbo
        raw = fbo.read(components=4, attachment=0, dtype="f4")
        attr = np.frombuffer(raw, np.float32).reshape(h, w, 4)[::-1, :, : self.channels]
        raw = fbo.read(components=1, attachment=1, dtype="i4")
        ids = np.frombuffer(raw, np.int32).reshape(h, w)[::-1] - 1
        raw = fbo.read(components=1, attachment=-1, dtype="f4")
        depth = np.frombuffer(raw, np.float32).reshape(h, w)[::-1]
        check_gl_error(self.ctx, f"while reading back a {h}x{w} mesh framebuffer")
        return GLRaster(
            coverage=ids >= 0,
            attributes=np.ascontiguousarray(attr),
            depth=np.ascontiguousarray(depth),
            triangle_id=np.ascontiguousarray(ids),
        )

    def render(self, clip_positions, attributes) -> GLRaster:
        """:meth:`upload`, :meth:`draw` and :meth:`read`."""
        self.upload(clip_positions, attributes)
        self.draw()
        return self.read()

    # ---------------------------------------------------------------------------------------

    def _release_vertex_data(self) -> None:
        for name in ("_vao", "_vbo_attr", "_vbo_clip"):
            obj = getattr(self, name)
            if obj is not None:
                obj.release()
                setattr(self, name, None)
        self.vertex_count = 0

    def release(self) -> None:
        """Release the buffers, the framebuffer and its attachments, the program (idempotent)."""
        fbo = getattr(self, "_fbo", None)
        if fbo is not None and self.ctx.fbo is fbo:
            self.ctx.detect_framebuffer(0).use()  # never leave a released framebuffer bound
        self._release_vertex_data()
        while self._objects:
            obj = self._objects.pop()
            if _is_live(obj):
                obj.release()  # Framebuffer.release does not release its attachments


# --------------------------------------------------------------------------------------------
# One-shot API


def render_mesh(
    ctx: moderngl.Context,
    clip_positions,
    faces,
    attributes,
    shape: tuple[int, int],
    *,
    cull_backfaces: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rasterize a triangle mesh with GL, as :func:`fresnelfit.raster.rasterize` followed by
    :func:`fresnelfit.raster.interpolate`.

    **Arguments:** ``clip_positions`` real ``[V, 4]`` (the vertices after the world-to-clip
    transform, before the divide), ``faces`` integer ``[F, 3]``, ``attributes`` real
    ``[V, K]`` with ``K`` in 1..4 (interpolated perspective-correctly), ``shape``
    ``(H, W)``; ``cull_backfaces`` drops triangles whose corners run clockwise in NDC.  All
    are rounded to float32.

    **Returns:** ``(coverage, attributes, depth)``: ``[H, W]`` bool, ``[H, W, K]`` float32 (0
    for background) and ``[H, W]`` float32 window depth (1 for background), row 0 at the top.
    Uploads, draws, reads back and releases everything (see :class:`GLMeshRenderer` to draw
    repeatedly, and for the covering triangle's index).

    **Raises:** ``ValueError``/``TypeError`` for bad arguments;
    :class:`~fresnelfit.gl.context.GLError` if GL reports an error or the framebuffer is
    incomplete.
    """
    attr = np.asarray(attributes)
    channels = attr.shape[1] if attr.ndim == 2 else 0
    if not 1 <= channels <= 4:
        raise ValueError(f"attributes must have shape [V, K] with K in 1..4; got {attr.shape}")
    with GLMeshRenderer(
        ctx, faces, shape, channels=channels, cull_backfaces=cull_backfaces
    ) as renderer:
        out = renderer.render(clip_positions, attr)
    return out.coverage, out.attributes, out.depth
