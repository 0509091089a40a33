"""Attributes at pixels: the differentiable half of rendering."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float, Int

from .rasterize import Fragments

__all__ = ["interpolate"]


def interpolate(
    attributes: Float[ArrayLike, "V K"],
    fragments: Fragments,
    faces: Int[ArrayLike, "F 3"],
) -> Float[Array, "H W K"]:
    """Per-pixel attributes ``[H, W, K]``: the covering face's vertex attributes blended with
    the fragments' perspective-correct barycentrics (0 for background pixels).

    Differentiable in ``attributes`` and, through ``fragments.barycentrics``, in the clip
    positions that :func:`~fresnelfit.raster.rasterize` was given.
    """
    attr = jnp.asarray(attributes)
    if attr.ndim != 2:
        raise ValueError(f"attributes must have shape [V, K]; got {tuple(attr.shape)}")
    if not isinstance(fragments, Fragments):
        raise TypeError(f"fragments must be Fragments; got {type(fragments).__name__}")
    f = jnp.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape [F, 3]; got {tuple(f.shape)}")
    return _interpolate(attr, fragments, f.astype(jnp.int32))


@jax.jit
def _interpolate(attr, fragments, faces):
    covered = fragments.triangle_id >= 0
    face = faces[jnp.where(covered, fragments.triangle_id, 0)]  # [H, W, 3]
    corners = attr[face]  # [H, W, 3, K]
    b = fragments.barycentrics.astype(attr.dtype)
    # (multiply-adds, not a batched dot: XLA's CPU dot with [H, W] batch dims is slow)
    out = b[..., 0:1] * corners[..., 0, :] + b[..., 1:2] * corners[..., 1, :]
    out = out + b[..., 2:3] * corners[..., 2, :]
    return jnp.where(covered[..., None], out, 0.0)
