"""The sampling core shared by every parameterization.

A map stores each mip level as an array ``[L, H, W, C]`` of ``L`` layers (1 for single-image
maps, 6 cube faces, 2 paraboloid halves).  Column ``j`` of a layer holds texture coordinate
``s = (j + 1/2) / W`` and row ``i`` holds ``t = (i + 1/2) / H``, so texel coordinates are
``x = s W - 1/2``, ``y = t H - 1/2`` and bilinear filtering mixes the four texels around
``(x, y)``.  Out-of-range texels either wrap (``s`` of a lat-long map), clamp to the edge
(GL_CLAMP_TO_EDGE), or - for cube maps - come from the adjacent face through a one-texel border
built by :func:`cube_border_table`, which is what GL_TEXTURE_CUBE_MAP_SEAMLESS does.

That texel-centred grid (``"centred"``) is the default of every axis.  An axis may instead be
``"nodal"``: its ``n`` texels sit on the ends and between them, at ``c = k / (n - 1)``, so
``x = c (n - 1)`` (a single texel: ``x = 0`` everywhere).  Lat-long maps in Mitsuba's and
OpenEXR's conventions use it (rows on the poles; OpenEXR's columns on the seam).

Everything here is differentiable in the texel values and in ``(s, t)``; the choice of texels
(``floor``) is piecewise constant.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["bilinear", "cube_border_table", "downsample", "nearest", "pad_cube"]

# Cube face bases in GL order +X, -X, +Y, -Y, +Z, -Z: a point on face k with face coordinates
# (sc, tc) in [-1, 1]^2 is the direction MA[k] + sc * SC[k] + tc * TC[k] (the GL table inverted).
CUBE_MA = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)
CUBE_SC = np.array(
    [[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], dtype=np.float64
)
CUBE_TC = np.array(
    [[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], dtype=np.float64
)


def cube_face_select(d):
    """GL face index of each direction ``d[..., 3]`` (NumPy or JAX), ties broken z, then y.

    The largest-magnitude component picks the axis; its sign the face.  GL leaves exact ties
    implementation-defined; this order is Mesa llvmpipe's (checked against it in
    tests/test_gl_cubemap.py).
    """
    xp = jnp if isinstance(d, jax.Array) else np
    ax, ay, az = (xp.abs(d[..., k]) for k in range(3))
    axis = xp.where((az >= ax) & (az >= ay), 2, xp.where(ay >= ax, 1, 0))
    comp = xp.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    return (2 * axis + (comp < 0)).astype(xp.int32)


@functools.cache
def cube_border_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sources of a cube's faces padded by one texel: ``(index[6, n+2, n+2, 3], weight[...])``.

    ``index[..., k]`` is a flat texel index ``(face * n + row) * n + col`` into the unpadded
    faces and ``weight[..., k]`` its weight, for the three sources ``k`` of each padded texel.
    Interior texels are themselves (weights 1, 0, 0).  A border texel beyond one edge is the
    edge texel of the adjacent face that its (virtual) centre direction falls on.  A border
    corner texel, which has no texel on any face, is the average of the three texels around the
    cube's corner (weights 1/3), as llvmpipe and the seamless-filtering extension do.
    """
    ext = np.arange(-1, n + 1)
    face, row, col = np.meshgrid(np.arange(6), ext, ext, indexing="ij")

    def source(f, i, j):
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        s, t = (j + 0.5) / n, (i + 0.5) / n
        d = CUBE_MA[f] + (2 * s - 1)[..., None] * CUBE_SC[f] + (2 * t - 1)[..., None] * CUBE_TC[f]
        f2 = cube_face_select(d)
        ma = np.abs(np.take_along_axis(d, (f2 // 2)[..., None], axis=-1)[..., 0])
        s2 = (np.sum(d * CUBE_SC[f2], axis=-1) / ma + 1) / 2
        t2 = (np.sum(d * CUBE_TC[f2], axis=-1) / ma + 1) / 2
        i2 = np.clip(np.floor(t2 * n), 0, n - 1).astype(np.int64)
        j2 = np.clip(np.floor(s2 * n), 0, n - 1).astype(np.int64)
        f2, i2, j2 = (np.where(inside, a, b) for a, b in ((f, f2), (i, i2), (j, j2)))
        return (f2 * n + i2) * n + j2

    out_i, out_j = (row < 0) | (row >= n), (col < 0) | (col >= n)
    corner = out_i & out_j
    ci, cj = np.clip(row, 0, n - 1), np.clip(col, 0, n - 1)
    first = source(face, np.where(corner, ci, row), np.where(corner, cj, col))
    index = np.stack([first, source(face, row, cj), source(face, ci, col)], axis=-1)
    weight = np.where(corner[..., None], 1.0 / 3.0, np.array([1.0, 0.0, 0.0]))
    return index.astype(np.int32), weight.astype(np.float32)


def pad_cube(faces: jax.Array) -> jax.Array:
    """Faces ``[6, n, n, C]`` with a one-texel seamless border: ``[6, n + 2, n + 2, C]``."""
    n, c = faces.shape[1], faces.shape[-1]
    index, weight = cube_border_table(n)
    flat = faces.reshape(6 * n * n, c)
    return jnp.einsum("...kc,...k->...c", flat[index], jnp.asarray(weight, faces.dtype))


_GRIDS = ("centred", "nodal")


def _axis(coord, size: int, padded: int, mode: str, grid: str = "centred"):
    """Two texel indices and the weight of the second along one axis (``mode``: repeat|clamp;
    ``grid``: "centred" or "nodal", see the module docstring).

    ``padded`` > ``size`` means the texels carry a border of ``(padded - size) // 2`` on each
    side; then indices are offset into it and never leave the array.
    """
    pad = (padded - size) // 2
    x = coord * size - 0.5 if grid == "centred" else coord * (size - 1)
    x0 = jnp.floor(x)
    frac = x - x0
    i0 = x0.astype(jnp.int32) + pad
    i1 = i0 + 1
    if mode == "repeat" and not pad:
        i0, i1 = jnp.mod(i0, size), jnp.mod(i1, size)
    else:  # clamp; with a border this only absorbs coordinates a rounding error outside [0, 1]
        i0, i1 = jnp.clip(i0, 0, padded - 1), jnp.clip(i1, 0, padded - 1)
    return i0, i1, frac


def bilinear(
    texels, layer, s, t, *, size, wrap_s: str = "clamp", grid_s="centred", grid_t="centred"
):
    """Bilinear lookup into ``texels[L, Hp, Wp, C]`` at texture coordinates ``(s, t)``.

    ``size = (H, W)`` is the unpadded layer size (``texels`` may carry a border, see
    :func:`pad_cube`); ``wrap_s`` is ``"repeat"`` or ``"clamp"``; ``t`` always clamps;
    ``grid_s``, ``grid_t``: each axis's texel grid, "centred" (default) or "nodal".
    ``layer``, ``s`` and ``t`` share a batch shape; the result is ``[..., C]``.
    """
    n_layers, hp, wp, c = texels.shape
    h, w = size
    flat = texels.reshape(n_layers * hp * wp, c)
    j0, j1, fx = _axis(s, w, wp, wrap_s, grid_s)
    i0, i1, fy = _axis(t, h, hp, "clamp", grid_t)
    r0, r1 = (layer * hp + i0) * wp, (layer * hp + i1) * wp

    def fetch(index):  # every index is in range by construction
        return flat.at[index].get(mode="promise_in_bounds")

    fx, fy = fx[..., None], fy[..., None]
    top = fetch(r0 + j0) * (1 - fx) + fetch(r0 + j1) * fx
    bottom = fetch(r1 + j0) * (1 - fx) + fetch(r1 + j1) * fx
    return top * (1 - fy) + bottom * fy


def _nearest_index(coord, size: int, grid: str):
    """The index of the texel nearest to ``coord`` along an axis (before wrapping/clamping)."""
    if grid == "centred":
        return jnp.floor(coord * size).astype(jnp.int32)
    return jnp.floor(coord * (size - 1) + 0.5).astype(jnp.int32)


def nearest(
    texels, layer, s, t, *, size, wrap_s: str = "clamp", grid_s="centred", grid_t="centred"
):
    """The texel containing ``(s, t)`` (GL_NEAREST); arguments as :func:`bilinear`.

    On a "nodal" axis the texel whose position is nearest (ties to the higher index)."""
    n_layers, hp, wp, c = texels.shape
    h, w = size
    pad_h, pad_w = (hp - h) // 2, (wp - w) // 2
    j = _nearest_index(s, w, grid_s)
    i = jnp.clip(_nearest_index(t, h, grid_t), 0, h - 1)
    j = jnp.mod(j, w) if wrap_s == "repeat" else jnp.clip(j, 0, w - 1)
    flat = texels.reshape(n_layers * hp * wp, c)
    return flat.at[(layer * hp + i + pad_h) * wp + j + pad_w].get(mode="promise_in_bounds")


@functools.cache
def _overlap(n_out: int, n_in: int) -> np.ndarray:
    """``[n_out, n_in]`` fractions of each input texel inside each output texel's footprint."""
    edges_out = np.arange(n_out + 1) * (n_in / n_out)
    lo = np.maximum(edges_out[:-1, None], np.arange(n_in)[None, :])
    hi = np.minimum(edges_out[1:, None], np.arange(1, n_in + 1)[None, :])
    return np.clip(hi - lo, 0.0, None).astype(np.float32)


def downsample(level, weights=None, *, shape, overlaps=None):
    """Average ``level[L, H, W, C]`` onto a coarser grid ``shape = (h, w)``.

    Each output texel averages the input texels its footprint covers (fractional overlaps for
    sizes that do not halve evenly), weighted by ``weights[L, H, W]`` (e.g. texel solid angles,
    so the integral of radiance is preserved) or uniformly when ``weights`` is None.  Output
    texels whose inputs all have zero weight fall back to the uniform average.  ``overlaps``:
    ``(wy [h, H], wx [w, W])``, the fraction of each input row (column) in each output row
    (column), for grids other than the texel-centred one (default: the centred grids').
    """
    h, w = shape
    if overlaps is None:
        wy = jnp.asarray(_overlap(h, level.shape[1]))
        wx = jnp.asarray(_overlap(w, level.shape[2]))
    else:
        wy, wx = (jnp.asarray(a, jnp.float32) for a in overlaps)
    box = (
        jnp.einsum("yi,xj,lijc->lyxc", wy, wx, level)
        / jnp.einsum("yi,xj->yx", wy, wx)[None, :, :, None]
    )
    if weights is None:
        return box
    num = jnp.einsum("yi,xj,lijc->lyxc", wy, wx, level * weights[..., None])
    den = jnp.einsum("yi,xj,lij->lyx", wy, wx, weights)[..., None]
    ok = den > 0
    return jnp.where(ok, num / jnp.where(ok, den, 1), box)
