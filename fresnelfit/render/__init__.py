r"""Rendering scenes with the JAX rasterizer, in three explicit stages (nvdiffrast's way).

1. **View samples** (:mod:`~fresnelfit.render.samples`): :func:`view_samples` rasterizes a
   :class:`Scene` for a camera at ``supersample x supersample`` samples per pixel and
   interpolates the world position, unit normal, attributes and unit view direction at every
   sample (:class:`ViewSamples`); :func:`covered` keeps the covered samples only.
2. **Shade** (:mod:`~fresnelfit.render.shaded`): :func:`shade` calls the shader on every sample
   (:mod:`fresnelfit.shading`'s one protocol, ``shader(inputs: ShadingInputs) -> [..., C]``),
   giving :class:`Shaded` samples.
3. **Resolve** (:mod:`~fresnelfit.render.resolved`): :func:`resolve` fills the samples no
   triangle covers with the ``background`` (a constant, one value per pixel, or an environment
   map looked up along the sample's ray) and averages each pixel's samples (the box filter):
   the image, or with ``buffers=True`` a :class:`RenderOutput` of per-pixel buffers.

:func:`render` and :func:`render_buffers` (:mod:`~fresnelfit.render.image`) are the three
stages for a camera, compiled as one program after rasterization; :func:`render_cube` and
:func:`render_dual_paraboloid` (:mod:`~fresnelfit.render.maps`) draw the scene from a
reflector's centre into a :class:`~fresnelfit.envmap.CubeMap` or
:class:`~fresnelfit.envmap.DualParaboloid` that samples correctly with the maps' own lookups
(render to texture, as the lecture does with FBOs).  :func:`fresnelfit.fit.fit` shades the
covered samples of its views through the same stages.

**Pixels and samples.**  ``supersample=k`` rasterizes and shades ``k x k`` samples per pixel at
sub-pixel centres (a ``kH x kW`` grid with the same camera) and averages them with equal weight:
the box reconstruction filter.  ``view`` is ``-ray`` for a camera (exact at each sample,
perspective or orthographic) and the unit vector toward the centre for the reflection maps.
Image shapes are ``shape = (H, W)``; a square map's texels per side are ``size``.

**Cube faces.**  Face ``k`` is a 90-degree view along the GL table's major axis ``ma`` with image
columns along ``sc`` and rows along ``tc`` (row 0 at ``t = 0``), so texel ``(i, j)`` of the
result is exactly the pixel whose ray is that texel's direction.  Seen from inside, this is a
mirrored camera (its view matrix has determinant -1), which only flips triangle winding; the
views draw both windings.

**Dual paraboloid.**  The lecture's vertex transform, per vertex: transform into the map's frame
(origin at the centre), divide by ``w``, let ``l`` be the length, normalize, divide ``x`` and ``y``
by ``z + 1`` (front; ``1 - z`` mirrored for the back), set depth to ``l`` remapped from
``[near, far]`` to ``[0, 1]`` and ``w = 1``.  Triangles are clipped at the hemisphere's rim
(``z = 0``) with a clip distance.  The transform is per vertex while the paraboloid bends straight
lines, so edges are only right for small triangles: the error falls as the scene is tessellated
more finely (about quadratically in the triangles' angular size, see ``tests/test_render.py``).
"""

from ..shading import ShadingInputs as ShadingInputs
from .image import render as render
from .image import render_buffers as render_buffers
from .maps import render_cube as render_cube
from .maps import render_dual_paraboloid as render_dual_paraboloid
from .resolved import RenderOutput as RenderOutput
from .resolved import resolve as resolve
from .samples import ViewSamples as ViewSamples
from .samples import covered as covered
from .samples import view_samples as view_samples
from .scene import Scene as Scene
from .shaded import Shaded as Shaded
from .shaded import shade as shade

__all__ = [
    "RenderOutput",
    "Scene",
    "Shaded",
    "ShadingInputs",
    "ViewSamples",
    "covered",
    "render",
    "render_buffers",
    "render_cube",
    "render_dual_paraboloid",
    "resolve",
    "shade",
    "view_samples",
]
