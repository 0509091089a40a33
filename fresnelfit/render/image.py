"""The image: the three stages composed, for a camera (:func:`render`, :func:`render_buffers`).

After rasterization, a view is one compiled program per scene structure, sample grid and
background kind (:func:`image_program`: interpolate, shade, resolve), so changing a material
value neither retraces nor recompiles.
"""

from __future__ import annotations

import jax
import numpy as np
from jaxtyping import Array, Float

from .. import _programs, raster
from .. import camera as _camera
from .._validate import is_traced
from ..envmap.convert import _LAYERS
from .resolved import RenderOutput, resolve
from .samples import _from_fragments, covered, from_fragments
from .scene import Scene, as_background, check_camera, check_scene, check_shape, check_supersample
from .shaded import shade, spectral_pays, spectral_shader

#: Covered samples of a tabulated view are padded to a multiple of this (one compilation for
#: views that cover about as many samples).
BUCKET = 4096
#: A view is shaded through a table (:func:`~fresnelfit.render.shaded.spectral_shader`) only
#: from this many (covered sample, texel) terms of the plain sum on: below, summing every
#: texel (about a second on two cores) costs less than making a table.
TABLE_TERMS = 1 << 30


@_programs.jit
def image_program(scene: Scene, fragments, toward, rays, background, k: int, buffers: bool):
    """Stages 1 (after rasterization) to 3 as one kept program: the samples of
    ``fragments`` (:func:`~fresnelfit.render.samples.from_fragments`), shaded by the scene's
    shader and resolved over ``background``."""
    samples = from_fragments(scene, fragments, toward, rays, k)
    return resolve(shade(samples, scene.shader), background, buffers=buffers)


def _camera_image(scene, camera, shape, supersample, background, buffers, kw):
    check_scene(scene)
    check_camera(camera)
    k = check_supersample(supersample)
    _, fine = check_shape(shape, k)
    bg = as_background(background)
    fragments = raster.rasterize(camera.project(scene.mesh.vertices), scene.mesh.faces, fine, **kw)
    rays = camera.ray_directions(fine)
    if (
        not buffers
        and spectral_pays(scene.shader)
        and not any(is_traced(x) for x in jax.tree.leaves((scene, fragments, rays)))
        and _terms(fragments, scene.shader.environment.map) >= TABLE_TERMS
    ):
        # A large map's exact lobes: shade the covered samples through a table made at
        # their reflection directions (lighting.ExactPhong; cost per sample its bands).
        samples = covered(_from_fragments(scene, fragments, -rays, rays, k), bucket=BUCKET)
        return covered_program(spectral_shader(scene.shader, samples), samples, bg)
    return image_program(scene, fragments, -rays, rays, bg, k, buffers)


def _terms(fragments, envmap) -> int:
    """The (covered sample, texel) terms of the plain sum for a view."""
    covered = int(np.count_nonzero(np.asarray(fragments.triangle_id) >= 0))
    return covered * int(np.prod(envmap.resolution)) * _LAYERS.get(type(envmap), 1)


@_programs.jit
def covered_program(shader, samples, background):
    """Stages 2 and 3 on covered samples (:func:`~fresnelfit.render.covered`) as one kept
    program: shaded by ``shader`` (tabulated at their directions) and resolved."""
    return resolve(shade(samples, shader), background)


def render(
    scene: Scene,
    camera: _camera.Camera,
    shape: tuple[int, int],
    *,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> Float[Array, "H W C"]:
    """The scene seen by ``camera``: ``[H, W, C]`` radiance for ``shape = (H, W)``, row 0 at
    the top; ``resolve(shade(view_samples(scene, camera, shape, supersample=k),
    scene.shader), background)``, compiled as one program after rasterization (keyword
    arguments go to :func:`fresnelfit.raster.rasterize`).

    ``supersample=k`` shades ``k x k`` samples per pixel, at the centres of a ``k x k`` grid of
    sub-pixels, and averages them with equal weight: a box filter over the pixel's square (as
    Mitsuba's ``box`` reconstruction filter), which anti-aliases silhouettes and sharp
    reflections.  ``background`` fills the samples no triangle covers: a finite scalar,
    ``[C]`` or ``[H, W, C]`` (one value per pixel), or an environment map
    (:class:`~fresnelfit.envmap.AbstractEnvMap` or :class:`~fresnelfit.lighting.Environment`),
    looked up along each sample's camera ray.  The shader must return a floating
    ``[kH, kW, C]`` array (``C >= 1``) for its ``[kH, kW, ...]`` inputs.

    Differentiable (``jax.grad``, ``eqx.filter_grad``) in the shader's parameters, the
    environment's texels and the mesh's vertices (through the barycentrics; coverage itself is
    piecewise constant).  Batches of materials or cameras go through ``eqx.filter_vmap``.

    **Raises** ``TypeError`` for a scene that is not a :class:`Scene`, a camera that is not a
    :class:`~fresnelfit.camera.Camera`, or a shader output that is not a floating array;
    ``ValueError`` (naming the shader and the expected shape) for a shader output of another
    shape, a bad shape, supersample or background; and what
    :func:`fresnelfit.raster.rasterize` raises, including
    :class:`~fresnelfit._validate.RequestTooLargeError` for an image too large for the
    machine's memory.  Under ``jit`` the shapes are still checked; values (a NaN background)
    are not.
    """
    return _camera_image(scene, camera, shape, supersample, background, False, kw)


def render_buffers(
    scene: Scene,
    camera: _camera.Camera,
    shape: tuple[int, int],
    *,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> RenderOutput:
    """:func:`render` and, beside the image, the per-pixel buffers of a :class:`RenderOutput`
    (coverage, position, normal, depth, view and reflection directions, the Fresnel term):
    ``resolve(..., buffers=True)``.  Arguments and errors as :func:`render`."""
    return _camera_image(scene, camera, shape, supersample, background, True, kw)
