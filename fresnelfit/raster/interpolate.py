"""Attributes at pixels: the differentiable half of rendering."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .. import _programs
from .._numerics import float_dtype
from .._validate import check_memory, is_traced
from ._checks import _check_faces, _check_finite_rows, _real_array
from .rasterize import Fragments

__all__ = ["interpolate"]


def _check_fragments(fragments) -> tuple[int, int]:
    if not isinstance(fragments, Fragments):
        raise TypeError(
            f"fragments must be the Fragments that raster.rasterize returns; got "
            f"{type(fragments).__name__}"
        )
    tid, bary, depth = fragments.triangle_id, fragments.barycentrics, fragments.depth
    shape = tuple(np.shape(tid))
    if len(shape) != 2 or tuple(np.shape(bary)) != (*shape, 3) or tuple(np.shape(depth)) != shape:
        raise ValueError(
            "fragments must hold triangle_id [H, W], barycentrics [H, W, 3] and depth [H, W]; "
            f"got {tuple(np.shape(tid))}, {tuple(np.shape(bary))} and {tuple(np.shape(depth))}"
        )
    if not jnp.issubdtype(tid.dtype, jnp.integer) or not jnp.issubdtype(bary.dtype, jnp.floating):
        raise TypeError(
            f"fragments must hold integer triangle ids and floating barycentrics; got "
            f"{tid.dtype} and {bary.dtype}"
        )
    return shape


def interpolate(
    attributes: Float[ArrayLike, "V K"],
    fragments: Fragments,
    faces: Int[ArrayLike, "F 3"],
) -> Float[Array, "H W K"]:
    """Per-pixel attributes ``[H, W, K]``: the covering face's vertex attributes blended with
    the fragments' perspective-correct barycentrics (0 for background pixels).

    ``attributes`` has one row per vertex of the mesh that was rasterized (``[V, K]``; integer
    values are converted to float32), ``faces`` are the faces that were rasterized (``[F, 3]``)
    and ``fragments`` what :func:`~fresnelfit.raster.rasterize` returned for them.
    Differentiable in ``attributes`` and, through ``fragments.barycentrics``, in the clip
    positions that :func:`~fresnelfit.raster.rasterize` was given.

    **Raises** (concrete arguments) ``TypeError`` for non-real attributes, non-integer faces or
    something other than :class:`Fragments`; ``ValueError`` for wrong or inconsistent shapes,
    NaN or Inf attributes, a face index outside ``[0, V)`` (fewer attribute rows than the
    faces' vertices) or a triangle id outside ``[-1, F)`` (fragments of other faces).  Under
    ``jit`` only shapes are checked; a pixel whose triangle id or face index is out of range
    then gets NaN (never a clamped, plausible-looking value).
    """
    h, w = _check_fragments(fragments)
    attr = _real_array(attributes, "attributes")
    if attr.ndim != 2:
        raise ValueError(f"attributes must have shape [V, K]; got {tuple(attr.shape)}")
    if attr.shape[0] == 0:
        raise ValueError("attributes must have at least one row (one per vertex)")
    _check_finite_rows(attr, "attributes")
    attr = jnp.asarray(attr)
    if not jnp.issubdtype(attr.dtype, jnp.floating):
        attr = attr.astype(float_dtype(attr))
    n_v, k = attr.shape
    f = _check_faces(faces, n_v, f"the rows of attributes (one per vertex; it has {n_v})")
    n_f = f.shape[0]
    check_memory(
        4 * h * w * (5 * k + 8),  # corners [H, W, 3, K], the result, ids and barycentrics
        f"interpolating {k} attributes at {h} x {w} pixels",
        hint="use a smaller image shape",
    )
    tid = fragments.triangle_id
    if not is_traced(tid):
        ta = np.asarray(tid)
        lo, hi = int(ta.min()), int(ta.max())
        if lo < -1 or hi >= n_f:
            bad = hi if hi >= n_f else lo
            raise ValueError(
                f"fragments.triangle_id holds {bad}, outside [-1, {n_f - 1}] for the {n_f} "
                "faces given: pass the faces that were rasterized"
            )
    return _interpolate(attr, fragments, f)


@_programs.jit
def _interpolate(attr, fragments, faces):
    covered = fragments.triangle_id >= 0
    n_v = attr.shape[0]
    # Out-of-range ids or indices (possible only under a trace) give NaN, not clamped rows.
    face = faces.at[jnp.where(covered, fragments.triangle_id, 0)].get(
        mode="fill", fill_value=n_v
    )  # [H, W, 3]
    corners = attr.at[face].get(mode="fill", fill_value=jnp.nan, wrap_negative_indices=False)
    b = fragments.barycentrics.astype(attr.dtype)
    # (multiply-adds, not a batched dot: XLA's CPU dot with [H, W] batch dims is slow)
    out = b[..., 0:1] * corners[..., 0, :] + b[..., 1:2] * corners[..., 1, :]
    out = out + b[..., 2:3] * corners[..., 2, :]
    return jnp.where(covered[..., None], out, 0.0)
