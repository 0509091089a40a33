"""Stage 3, resolve: shaded samples into pixels (the background where no triangle covers a
sample, then the box reconstruction filter over each pixel's ``k x k`` samples)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._numerics import safe_normalize
from ..envmap import AbstractEnvMap
from ..lighting import Environment
from .scene import as_background
from .shaded import Shaded


class RenderOutput(NamedTuple):
    """An image and the per-pixel buffers fitting needs (``resolve(..., buffers=True)``,
    :func:`~fresnelfit.render.render_buffers`).

    Every buffer is the mean over the pixel's *covered* samples (``supersample**2`` per pixel),
    directions renormalized: ``coverage`` ``[H, W]`` the fraction of covered samples (0 to 1),
    ``position`` ``[H, W, 3]`` world points, ``normal`` ``[H, W, 3]`` (None without mesh
    normals), ``depth`` ``[H, W]`` window depth in [0, 1], ``view`` ``[H, W, 3]`` toward the
    eye, ``reflection`` ``[H, W, 3]`` = ``reflect(view, normal)`` toward the environment (None
    without normals) and ``fresnel`` ``[H, W, c]`` the shader's Fresnel term (None unless the
    shader has one).  Pixels with no covered sample hold 0, depth 1.  ``image`` ``[H, W, C]``
    is what :func:`~fresnelfit.render.render` returns.
    """

    image: Float[Array, "H W C"]
    coverage: Float[Array, "H W"]
    position: Float[Array, "H W 3"]
    normal: Float[Array, "H W 3"] | None
    depth: Float[Array, "H W"]
    view: Float[Array, "H W 3"]
    reflection: Float[Array, "H W 3"] | None
    fresnel: Float[Array, "H W c"] | None


def box(x: jax.Array, k: int, lead: int = 0) -> jax.Array:
    """Mean over each pixel's ``k x k`` samples: ``[*L, kH, kW, ...] -> [*L, H, W, ...]``
    (``lead`` = ``len(L)``)."""
    if k == 1:
        return x
    pre, (kh, kw), post = x.shape[:lead], x.shape[lead : lead + 2], x.shape[lead + 2 :]
    x = x.reshape(*pre, kh // k, k, kw // k, k, *post)
    return x.mean(axis=(lead + 1, lead + 3))


def _background(bg, rays, grid: tuple[int, ...], c: int, k: int, dtype) -> jax.Array:
    """The background radiance of every sample of the grid ``[*G, C]``."""
    if isinstance(bg, AbstractEnvMap | Environment):
        out = bg.sample(rays) if isinstance(bg, AbstractEnvMap) else bg.radiance(rays)
        if out.shape[-1] != c:
            raise ValueError(f"background map has {out.shape[-1]} channels; the shader returns {c}")
        return out.astype(dtype)
    h, w = grid[-2] // k, grid[-1] // k
    shape = tuple(bg.shape)
    # A scalar, one value per channel, or one per pixel (and channel): nothing else, so that
    # no shape is accepted at one supersample and refused at another.
    if shape not in ((), (1,), (c,), (h, w, 1), (h, w, c)):
        raise ValueError(
            f"background must be a scalar, [C] = [{c}] or [H, W, C] = [{h}, {w}, {c}] (it "
            f"fills pixels no triangle covers), or an environment map; got shape {list(shape)}"
        )
    if len(shape) == 3 and k > 1:
        bg = jnp.repeat(jnp.repeat(bg, k, axis=0), k, axis=1)  # one value per pixel
    return jnp.broadcast_to(bg.astype(dtype), (*grid, c))


def _on_grid(samples, values: jax.Array, fill: jax.Array) -> jax.Array:
    """Per-sample ``values`` ``[*S, C]`` placed on the grid ``[*G, C]``: where covered for a
    full grid, at ``index`` for covered samples (``fill`` elsewhere)."""
    if samples.index is None:
        return jnp.where(samples.mask[..., None], values, fill)
    c = values.shape[-1]
    flat = jnp.concatenate([fill.reshape(-1, c), jnp.zeros((1, c), fill.dtype)])
    return flat.at[samples.index].set(values)[:-1].reshape(fill.shape)


def _buffers(shaded: Shaded, image: jax.Array) -> RenderOutput:
    samples, k = shaded.samples, shaded.samples.supersample
    lead = samples.mask.ndim - 2
    m = samples.mask.astype(image.dtype)
    count = box(m, k, lead)
    safe = jnp.where(count > 0, count, 1.0)

    def mean(x):  # per-sample values [*S, n] -> the mean over each pixel's covered samples
        grid = _on_grid(samples, x, jnp.zeros((*samples.mask.shape, x.shape[-1]), x.dtype))
        return box(grid * m[..., None], k, lead) / safe[..., None]

    def unit_mean(x):
        return safe_normalize(jnp.where((count > 0)[..., None], mean(x), 0))

    n, v = samples.normal, samples.view
    reflection = None
    if n is not None:
        reflection = unit_mean(2 * jnp.sum(n * v, -1, keepdims=True) * n - v)
    depth = box(samples.depth * m, k, lead) / safe
    return RenderOutput(
        image=image,
        coverage=count,
        position=mean(samples.position),
        normal=None if n is None else unit_mean(n),
        depth=jnp.where(count > 0, depth, 1.0),
        view=unit_mean(v),
        reflection=reflection,
        fresnel=None if (f := shaded.fresnel) is None else mean(f),
    )


def resolve(shaded: Shaded, background=0.0, *, buffers: bool = False):
    """Stage 3: the image of ``shaded`` samples ``[H, W, C]`` (``[V, H, W, C]`` for several
    views): each sample's colour where a triangle covers it, ``background`` elsewhere, then
    the mean of each pixel's ``k x k`` samples (the box reconstruction filter, as Mitsuba's
    ``box``).  ``background`` is a finite scalar, ``[C]`` or ``[H, W, C]`` (one value per
    pixel), or an environment map (:class:`~fresnelfit.envmap.AbstractEnvMap` or
    :class:`~fresnelfit.lighting.Environment`) looked up along each sample's ray.  With
    ``buffers=True``, a :class:`RenderOutput` (the image and the per-pixel buffers).

    **Raises** ``ValueError`` for a background of another shape or channel count.
    """
    if not isinstance(shaded, Shaded):
        raise TypeError(f"shaded must be fresnelfit.render.Shaded; got {type(shaded).__name__}")
    samples, colour = shaded.samples, shaded.colour
    k, grid = samples.supersample, samples.mask.shape
    bg = as_background(background)
    fill = _background(bg, samples.ray, grid, colour.shape[-1], k, colour.dtype)
    image = box(_on_grid(samples, colour, fill), k, len(grid) - 2)
    return _buffers(shaded, image) if buffers else image
