"""Scenes rendered by OpenGL: the GL reference for :mod:`fresnelfit.render`.

The same :class:`fresnelfit.render.Scene` (mesh, shader, attributes) is drawn by GL, from a
camera (:func:`render`), into the six faces of a cube map from a reflector's centre
(:func:`render_cube`) and into a dual-paraboloid map with the lecture's paraboloid transform in a
vertex shader (:func:`render_dual_paraboloid`).  Results are NumPy arrays in fresnelfit's
conventions (row 0 at the top of a camera image; cube faces in GL order with texel row ``i`` at
``t = (i + 1/2) / N``; paraboloid halves front then back), so they compare with the JAX results
with no flips.

    ctx = fresnelfit.gl.create_context()
    image = fresnelfit.gl.render.render(ctx, scene, camera, (H, W), supersample=2)
    faces = fresnelfit.gl.render.render_cube(ctx, scene, centre, 256, method="fbo")
    faces = fresnelfit.gl.render.render_cube(ctx, scene, centre, 256, method="copy")
    halves = fresnelfit.gl.render.render_dual_paraboloid(ctx, scene, centre, 256)

    with fresnelfit.gl.render.GLRenderer(ctx, scene) as r:  # upload once, draw many times
        cube = r.render_cube_texture(centre, 256, mipmaps=True)  # a moderngl.TextureCube
        with GLRenderer(ctx, mirror_scene, environment=cube) as m:  # dynamic reflections
            image = m.render(camera, (H, W))

**Shading.**  The default shader (the scene's attributes, 1 to 4 channels) and the
:mod:`fresnelfit.shading` shaders (:class:`~fresnelfit.gl.shading.GLShading`: ``Coated``,
``Plastic``) have GL counterparts; other Python shaders do not (``TypeError``).  The view
direction is ``-ray`` for a camera (the ray through the sample, from the inverse projection of
its window position, as :meth:`fresnelfit.camera.Camera.ray_directions`) and the unit vector
toward the centre for the reflection maps; normals are interpolated and normalized per sample.
``background`` is a constant (scalar or ``[C]``) or a :class:`~fresnelfit.envmap.CubeMap`
(or an :class:`~fresnelfit.lighting.Environment` of one) looked up along each sample's ray.
``supersample=k`` (camera views) draws ``kH x kW`` samples and averages each ``k x k`` block
(the box filter of :func:`fresnelfit.render.render`).

**The two render-to-texture methods** (``method=``, :meth:`GLRenderer.render_cube_texture`):

* ``"fbo"``: each face of a float32 cube texture is attached in turn to a framebuffer
  (``glFramebufferTexture2D`` with ``GL_TEXTURE_CUBE_MAP_POSITIVE_X + face``; see
  :class:`~fresnelfit.gl.framebuffer.RenderTarget`) and drawn into directly;
* ``"copy"``: each face is drawn into a 2D texture and copied into the cube face on the GPU
  (``glCopyTexSubImage2D``), one extra copy per face.

Both produce the same texels.  Face ``k`` is drawn with the view along the GL table's ``ma``,
``sc`` to the right and ``tc`` up in window coordinates, so that window row ``i`` lands in
texel row ``i`` (``t`` increasing), as GL's ``samplerCube`` reads it.  ``mipmaps=True``
generates the texture's mip chain (``glGenerateMipmap``: 2x2 box averages, as
``with_mipmaps(weighting="box")``).  Drawing into a texture the scene's shader or background
samples is a feedback loop: :func:`fresnelfit.gl.framebuffer.check_no_feedback` raises
``ValueError`` before the draw.

**Dual paraboloid.**  The vertex shader applies ``paraboloid_clip`` (``shaders/paraboloid.glsl``,
the lecture's transform, as :func:`fresnelfit.render.render_dual_paraboloid`) and clips the
rim with ``gl_ClipDistance[0]``; clip-space ``y`` is negated so that window row ``i`` is texel
row ``i``.

Every draw checks ``ctx.error`` before and after (raising
:class:`~fresnelfit.gl.context.GLError`), uses the depth test ``GL_LESS`` with float32 depth
and no other state (:func:`fresnelfit.gl._gl._drawing_into`), and restores the context's
settings, framebuffer and texture bindings afterwards.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import camera as _camera
from .. import render as _render
from .._validate import check_resolution
from ._cubemap import read_cube
from ._gl import _is_live
from ._scene import SceneDrawer
from .context import check_gl_error
from .framebuffer import RenderTarget, check_no_feedback

if TYPE_CHECKING:
    import moderngl

__all__ = ["METHODS", "GLRenderer", "render", "render_cube", "render_dual_paraboloid"]

#: Render-to-texture methods of :func:`render_cube`; the first is the default.
METHODS = ("fbo", "copy")


def _box(image: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return image
    h, w = image.shape[0] // k, image.shape[1] // k
    return image.reshape(h, k, w, k, *image.shape[2:]).mean(axis=(1, 3), dtype=np.float64)


class GLRenderer(SceneDrawer):
    """A :class:`fresnelfit.render.Scene` uploaded to GL once and drawn many times.

    **Arguments:** ``ctx``; ``scene``; ``background`` (keyword): a constant or a cube map
    (module docstring); ``environment``: a ``moderngl.TextureCube`` the scene's mirror shader
    samples instead of its own map (:class:`~fresnelfit.gl.shading.GLShading`);
    ``cull_backfaces`` (camera views only, as :func:`fresnelfit.raster.rasterize`).

    Methods: :meth:`render` (a camera view), :meth:`render_cube_texture` (into a cube texture,
    either method), :meth:`render_cube` (its faces read back), :meth:`render_dual_paraboloid`.
    Use as a context manager or call :meth:`release`.  Uploading and drawing are
    :class:`fresnelfit.gl._scene.SceneDrawer`'s.
    """

    # ---- camera views ----------------------------------------------------------------------

    def _draw_view(self, target: RenderTarget, view: np.ndarray, projection: np.ndarray) -> None:
        """Draw the scene seen through ``view`` and ``projection`` (float64 4x4) into all of
        ``target``: a camera's view, or a cube face's."""
        size = (target.height, target.width)
        world_to_clip = projection @ view
        self._draw(
            target,
            "camera",
            world_to_clip=world_to_clip,
            projection=projection,
            view=view,
            size=size,
        )

    def render(self, camera, shape, *, supersample: int = 1) -> np.ndarray:
        """The scene seen by ``camera`` (a :class:`fresnelfit.camera.Camera`): float32
        ``[H, W, C]``, row 0 at the top; ``supersample`` as :func:`fresnelfit.render.render`."""
        self._check_live()
        _render.scene.check_camera(camera)
        h, w = check_resolution(shape)
        k = _render.scene.check_supersample(supersample)
        view = np.asarray(camera.view, np.float64)
        projection = np.asarray(camera.projection, np.float64)
        with RenderTarget(self.ctx, (k * h, k * w)) as target:
            self._draw_view(target, view, projection)
            image = target.read()[::-1, :, : self.channels]  # window row 0 is the bottom
        return _box(image, k).astype(np.float32)

    # ---- cube maps -----------------------------------------------------------------------

    def render_cube_texture(
        self,
        center,
        size: int,
        *,
        near: float = 0.01,
        far: float = 100.0,
        method: str = "fbo",
        mipmaps: bool = False,
        into=None,
    ) -> moderngl.TextureCube:
        """Render the six faces from ``center`` into a float32 cube texture (GL face order,
        world-aligned: GLSL's ``texture(cube, d)`` is what a ray from ``center`` along ``d``
        sees) by ``method`` ``"fbo"`` or ``"copy"`` (module docstring); ``mipmaps=True`` then
        runs ``glGenerateMipmap``.  ``into``: an existing RGBA float32 cube texture of
        ``size`` texels to draw into (else a new one, which the caller releases).
        Raises ``ValueError`` for a feedback loop (``into`` sampled by this renderer)."""
        self._check_live()
        c = _render.scene.check_center(center)
        _render.scene.check_near_far(near, far)
        n = _render.scene.check_size(size)
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}; got {method!r}")
        ctx = self.ctx
        if into is None:
            cube = ctx.texture_cube((n, n), 4, dtype="f4")
        else:
            if not _is_live(into) or tuple(into.size) != (n, n):
                raise ValueError(f"into must be a live {n}x{n} cube texture")
            cube = into
        check_no_feedback(cube, self.sampled_textures, "rendering into this cube texture")
        projection = np.asarray(_camera.perspective(np.pi / 2, 1.0, near, far), np.float64)
        try:
            with RenderTarget(ctx, n) as target:
                for face in range(6):
                    # GL's orientation of face k: fresnelfit's mirrored face view with eye y
                    # flipped (y = +tc), so that window row i is texel row i.
                    view = np.diag([1.0, -1.0, 1.0, 1.0]) @ _camera.cube_face_view(face, c)
                    if method == "fbo":
                        target.attach_cube_face(cube, face)
                    self._draw_view(target, view, projection)
                    if method == "copy":
                        target.copy_to_cube_face(cube, face)
                if method == "fbo":
                    target.attach_own_texture()
            if mipmaps:
                cube.build_mipmaps()
            check_gl_error(ctx, f"while rendering a {n}x{n} cube map ({method})")
        except BaseException:
            if into is None:
                cube.release()
            raise
        return cube

    def render_cube(self, center, size: int, **kw) -> np.ndarray:
        """:meth:`render_cube_texture` read back: float32 ``[6, N, N, C]`` (GL face order, row
        ``i`` at ``t = (i + 1/2) / N``), or with ``mipmaps=True`` a list of such arrays, one per
        mip level (``[6, N >> l, N >> l, C]``)."""
        mipmaps = kw.get("mipmaps", False)
        cube = self.render_cube_texture(center, size, **kw)
        try:
            levels = read_cube(cube, self.channels, all_levels=mipmaps)
        finally:
            if kw.get("into") is None:
                cube.release()
        return levels if mipmaps else levels[0]

    # ---- dual paraboloid -----------------------------------------------------------------

    def render_dual_paraboloid(
        self, center, size: int, *, near: float = 0.01, far: float = 100.0
    ) -> np.ndarray:
        """The lecture's dual-paraboloid map from ``center``: float32 ``[2, N, N, C]`` (front,
        back; row ``i`` at ``t = (i + 1/2) / N``), as
        :func:`fresnelfit.render.render_dual_paraboloid`."""
        self._check_live()
        c = _render.scene.check_center(center)
        _render.scene.check_near_far(near, far)
        n = _render.scene.check_size(size)
        halves = []
        with RenderTarget(self.ctx, n) as target:
            for layer in (0, 1):
                self._draw(
                    target,
                    "paraboloid",
                    eye=c,
                    center=c,
                    layer=layer,
                    near=near,
                    far=far,
                    size=(n, n),
                )
                halves.append(target.read()[:, :, : self.channels])
        return np.stack(halves)


# --------------------------------------------------------------------------------------------
# One-shot API


def render(ctx, scene, camera, shape, *, supersample=1, background=0.0, cull_backfaces=False):
    """GL's :func:`fresnelfit.render.render`: float32 ``[H, W, C]``, row 0 at the top (see the
    module docstring for the shaders and backgrounds GL supports)."""
    with GLRenderer(ctx, scene, background=background, cull_backfaces=cull_backfaces) as r:
        return r.render(camera, shape, supersample=supersample)


def render_cube(
    ctx,
    scene,
    center,
    size,
    *,
    near=0.01,
    far=100.0,
    background=0.0,
    method="fbo",
    mipmaps=False,
):
    """GL's :func:`fresnelfit.render.render_cube` by ``method`` ``"fbo"`` or ``"copy"``:
    float32 ``[6, N, N, C]`` faces (a list per mip level with ``mipmaps=True``)."""
    with GLRenderer(ctx, scene, background=background) as r:
        return r.render_cube(center, size, near=near, far=far, method=method, mipmaps=mipmaps)


def render_dual_paraboloid(ctx, scene, center, size, *, near=0.01, far=100.0, background=0.0):
    """GL's :func:`fresnelfit.render.render_dual_paraboloid`: float32 ``[2, N, N, C]``
    (front, back), by the paraboloid vertex shader."""
    with GLRenderer(ctx, scene, background=background) as r:
        return r.render_dual_paraboloid(center, size, near=near, far=far)
