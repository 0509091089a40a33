"""Stage 1, view samples: a scene rasterized and interpolated at every sample of a view.

:func:`view_samples` rasterizes the scene for a camera at ``supersample x supersample``
samples per pixel and interpolates, at every sample, the world position, the unit normal, the
attributes and the unit view direction (:class:`ViewSamples`); :func:`covered` keeps only the
samples the mesh covers, of one view or several, which is all a fit needs to shade.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .. import _programs, raster
from .. import camera as _camera
from .._numerics import safe_normalize
from ..shading import ShadingInputs
from .scene import Scene, check_camera, check_scene, check_shape, check_supersample


class ViewSamples(eqx.Module):
    """Every sample of a view (or, :func:`covered`, the covered ones), ready to shade.

    The per-sample fields have the samples' shape ``S``: the sample grid ``G = [kH, kW]``
    (``[V, kH, kW]`` for several views) or, for covered samples, ``[M]``: world ``position``
    ``[*S, 3]``, unit ``normal`` ``[*S, 3]`` (None without mesh normals), interpolated
    ``attributes`` ``[*S, K]`` (None without attributes) and the unit ``view`` direction
    ``[*S, 3]`` toward the eye.  The grid fields cover every sample of the grid: ``mask``
    ``[*G]`` (covered), ``depth`` ``[*G]`` (window depth, 1 where uncovered) and ``ray``
    ``[*G, 3]`` (the world direction a background map is looked up along).  ``index`` ``[M]``
    is the flat grid index of each covered sample (None for a full grid; padding entries
    index one past the grid's end and are dropped when resolved).  ``supersample`` = k.
    Uncovered samples of a full grid have ``normal = view`` and zero position and attributes.
    A pytree: it goes through ``jit`` and ``vmap`` as data.
    """

    position: Float[Array, "*S 3"]
    normal: Float[Array, "*S 3"] | None
    attributes: Float[Array, "*S K"] | None
    view: Float[Array, "*S 3"]
    mask: Bool[Array, "*G"]
    depth: Float[Array, "*G"]
    ray: Float[Array, "*G 3"]
    index: Int[Array, " M"] | None
    supersample: int = eqx.field(static=True)

    @property
    def inputs(self) -> ShadingInputs:
        """What a shader sees (:class:`~fresnelfit.shading.ShadingInputs`)."""
        return ShadingInputs(self.position, self.normal, self.attributes, self.view)

    @property
    def shape(self) -> tuple[int, ...]:
        """The resolved image's shape: ``(H, W)`` (``(V, H, W)`` for several views)."""
        k = self.supersample
        *lead, kh, kw = self.mask.shape
        return (*lead, kh // k, kw // k)


def _unit_where(x: jax.Array, keep: jax.Array, fallback) -> jax.Array:
    """``x`` normalized where ``keep`` and non-zero; ``fallback`` elsewhere."""
    return safe_normalize(jnp.where(keep[..., None], x, 0), fallback)


def from_fragments(scene: Scene, fragments, toward, ray, supersample: int) -> ViewSamples:
    """The samples of ``fragments`` (a rasterization of ``scene.mesh``): ``toward`` is the
    samples' view direction ``[kH, kW, 3]`` or, for views from a point, that ``[3]`` point
    (the view then points from each surface point toward it); ``ray`` the world rays of the
    grid's samples."""
    mesh, mask = scene.mesh, fragments.mask
    position = raster.interpolate(mesh.vertices, fragments, mesh.faces)
    up = jnp.zeros_like(position).at[..., 2].set(1.0)
    if toward.ndim == 1:
        view = _unit_where(toward.astype(position.dtype) - position, mask, up)
    else:
        view = toward.astype(position.dtype)
    normal = attributes = None
    if mesh.normals is not None:
        normal = raster.interpolate(mesh.normals, fragments, mesh.faces)
        normal = _unit_where(normal, mask, view)
    if scene.attributes is not None:
        attributes = raster.interpolate(scene.attributes, fragments, mesh.faces)
    return ViewSamples(
        position, normal, attributes, view, mask, fragments.depth, ray, None, supersample
    )


_from_fragments = _programs.jit(from_fragments)


def view_samples(
    scene: Scene,
    camera: _camera.Camera,
    shape: tuple[int, int],
    *,
    supersample: int = 1,
    **kw,
) -> ViewSamples:
    """Stage 1: ``scene`` rasterized for ``camera`` at ``supersample x supersample`` samples
    per pixel of an image of ``shape = (H, W)`` (sub-pixel centres of a ``kH x kW`` grid, the
    same camera), interpolated at every sample (:class:`ViewSamples`).  Keyword arguments go
    to :func:`fresnelfit.raster.rasterize`.  ``view`` is ``-ray``, exact at each sample for
    perspective and orthographic cameras.

    **Raises** ``TypeError`` for a scene or camera of the wrong type; ``ValueError`` for a bad
    shape or supersample; and what :func:`fresnelfit.raster.rasterize` raises, including
    :class:`~fresnelfit._validate.RequestTooLargeError`.
    """
    check_scene(scene)
    check_camera(camera)
    k = check_supersample(supersample)
    _, fine = check_shape(shape, k)
    fragments = raster.rasterize(camera.project(scene.mesh.vertices), scene.mesh.faces, fine, **kw)
    rays = camera.ray_directions(fine)
    return _from_fragments(scene, fragments, -rays, rays, k)


def shared_capacities(clips, faces, shape, kw, clip_distances=None) -> dict:
    """``kw`` with one ``max_tile_pairs`` and ``max_clipped_triangles`` for several views of one
    mesh (``clips``: their clip positions): the largest any view needs
    (:func:`fresnelfit.raster.capacities`), unless ``kw`` gives them.  By default each view's
    own need would be a static shape of its own, compiled on its own (six compilations of the
    rasterizer for a cube map); shared, the views compile once."""
    if "max_tile_pairs" in kw and "max_clipped_triangles" in kw:
        return kw
    pairs, clipped = raster.capacities(
        jnp.stack(clips),
        faces,
        shape,
        cull_backfaces=kw.get("cull_backfaces", False),
        clip_distance=None if clip_distances is None else jnp.stack(clip_distances),
    )
    return {"max_tile_pairs": pairs, "max_clipped_triangles": clipped, **kw}


def covered(samples: ViewSamples | Sequence[ViewSamples], *, bucket: int = 1) -> ViewSamples:
    """Only the covered samples of one view, or of several views of one size together (grid
    ``[V, kH, kW]``): per-sample fields ``[M, ...]`` with their flat grid ``index``, so that
    shading costs the covered samples only; :func:`~fresnelfit.render.resolve` puts them back
    in the grid.  ``M`` is padded up to a multiple of ``bucket`` with copies of the first
    sample (written to a scratch entry and dropped), so that views of other objects with as
    many samples give the same shapes (one compilation).  Concrete samples only (NumPy
    indexing): ``ValueError`` if no sample is covered."""
    many = not isinstance(samples, ViewSamples)
    views = list(samples) if many else [samples]
    if not views or any(not isinstance(s, ViewSamples) or s.index is not None for s in views):
        raise TypeError("samples must be full-grid ViewSamples (from view_samples), or a list")
    k = views[0].supersample
    grid = views[0].mask.shape
    if any(s.mask.shape != grid or s.supersample != k for s in views):
        raise ValueError("views resolved together must share their shape and supersample")
    stack = np.stack if many else (lambda xs: xs[0])
    mask = np.asarray(stack([np.asarray(s.mask) for s in views]))
    index = np.flatnonzero(mask)
    if index.size == 0:
        raise ValueError("the mesh covers no sample of any view: check the cameras and the mesh")
    pad = (-index.size) % max(int(bucket), 1)
    picked = np.concatenate([index, np.full(pad, index[0])])

    def gather(name):
        if getattr(views[0], name) is None:
            return None
        parts = [np.asarray(getattr(s, name)) for s in views]
        flat = np.concatenate([p.reshape(-1, p.shape[-1]) for p in parts])
        return jnp.asarray(flat[picked])

    def grid_field(name):
        return jnp.asarray(stack([np.asarray(getattr(s, name)) for s in views]))

    return ViewSamples(
        gather("position"),
        gather("normal"),
        gather("attributes"),
        gather("view"),
        jnp.asarray(mask),
        grid_field("depth"),
        grid_field("ray"),
        jnp.asarray(np.concatenate([index, np.full(pad, mask.size)]), jnp.int32),
        k,
    )
