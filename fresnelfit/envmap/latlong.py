"""Cylindrical (latitude-longitude, equirectangular) environment maps."""

from __future__ import annotations

import functools
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._numerics import safe_sqrt
from . import _sampling, _solid_angle
from ._base import AbstractEnvMap, TexCoords, _as_image, _as_rotation, _rows_times, gridclassmethod

__all__ = ["CONVENTIONS", "LatLong"]

#: Texel-grid conventions of :class:`LatLong`: ``convention -> (column grid, row grid)``.
#: "centred": texel ``k`` of ``n`` at ``(k + 1/2) / n``; "nodal": at ``k / (n - 1)`` (on the
#: poles for rows; for columns on the seam, the first and last column being one longitude).
CONVENTIONS: dict[str, tuple[str, str]] = {
    "fresnelfit": ("centred", "centred"),
    "mitsuba": ("centred", "nodal"),
    "openexr": ("nodal", "nodal"),
}
DEFAULT_CONVENTION = "fresnelfit"


def check_convention(convention, name: str = "convention") -> str:
    """``convention`` if it names a lat-long grid convention, else ``ValueError``."""
    if not isinstance(convention, str) or convention not in CONVENTIONS:
        raise ValueError(f"{name} must be one of {tuple(CONVENTIONS)}; got {convention!r}")
    return convention


# ---- the grids along one axis (float64 NumPy, cached) ---------------------------------------


def _positions(n: int, grid: str) -> np.ndarray:
    """Texel positions (texture coordinates) along an axis of ``n`` texels.

    A single nodal texel sits at 1/2 (as OpenEXR puts a one-pixel axis at latitude or
    longitude 0); lookups along that axis are constant.
    """
    k = np.arange(n, dtype=np.float64)
    if grid == "centred":
        return (k + 0.5) / n
    return np.full(1, 0.5) if n == 1 else k / (n - 1)


def _cells(n: int, grid: str) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)``: each texel's cell (footprint) along an axis, clipped to [0, 1].

    Centred: ``[k / n, (k + 1) / n]``; nodal: ``[(k - 1/2) / (n - 1), (k + 1/2) / (n - 1)]``
    clipped, so the end texels cover half a cell (``[0, 1]`` for a single texel).
    """
    k = np.arange(n, dtype=np.float64)
    if grid == "centred":
        return k / n, (k + 1) / n
    if n == 1:
        return np.zeros(1), np.ones(1)
    return np.maximum(0.0, (k - 0.5) / (n - 1)), np.minimum(1.0, (k + 0.5) / (n - 1))


@functools.cache
def _sub_positions(n: int, grid: str, k: int, seam: bool) -> np.ndarray:
    """``[n k]`` positions: ``k`` stratified points of every texel's cell (its position for 1).

    On a ``seam`` axis (nodal and periodic: OpenEXR's columns) the first and last texel are
    one longitude: both get the first texel's points, which span its whole cell across the
    seam (``u`` from ``-1/(2 (n - 1))`` to ``1/(2 (n - 1))``), so they get equal values.
    """
    if k == 1:
        pos = _positions(n, grid)
        if seam and n > 1:
            pos[-1] = pos[0]
        return pos
    frac = (np.arange(k, dtype=np.float64) + 0.5) / k
    if seam and n > 1:
        c = np.arange(n, dtype=np.float64)
        c[-1] = 0
        lo, hi = (c - 0.5) / (n - 1), (c + 0.5) / (n - 1)
    else:
        lo, hi = _cells(n, grid)
    return (lo[:, None] + frac[None, :] * (hi - lo)[:, None]).reshape(-1)


def _measure(a, b, solid: bool):
    """Length of ``[a, b]`` in the texture coordinate, or (rows, ``solid``) its band's
    ``cos(pi a) - cos(pi b)``, proportional to the band's solid angle."""
    if solid:
        return np.cos(np.pi * a) - np.cos(np.pi * b)
    return b - a


@functools.cache
def _axis_overlaps(n_out: int, n_in: int, grid: str, seam: bool, solid: bool) -> np.ndarray:
    """``[n_out, n_in]``: the fraction of each input texel's cell inside each output texel's.

    Fractions of length (or, ``solid``, of a row band's solid angle: exact partitions, so a
    solid-angle-weighted mip step preserves the integral).  On a ``seam`` axis the first and
    last output texels both average over the whole seam cell (both its halves).
    """
    if grid == "centred":
        return _sampling._overlap(n_out, n_in).astype(np.float64)
    lo_i, hi_i = _cells(n_in, grid)
    lo_o, hi_o = _cells(n_out, grid)
    pieces = [[(a, b)] for a, b in zip(lo_o, hi_o, strict=True)]
    if seam and n_out > 1:
        whole = [(lo_o[0], hi_o[0]), (lo_o[-1], hi_o[-1])]
        pieces[0] = pieces[-1] = whole
    out = np.zeros((n_out, n_in))
    size = _measure(lo_i, hi_i, solid)
    for o, cell in enumerate(pieces):
        for a, b in cell:
            lo, hi = np.maximum(a, lo_i), np.minimum(b, hi_i)
            out[o] += np.where(hi > lo, _measure(lo, np.maximum(lo, hi), solid), 0.0)
    return out / np.where(size > 0, size, 1.0)


@functools.cache
def _grid_solid_angles(height: int, width: int, convention: str) -> np.ndarray:
    """Exact texel solid angles ``[H, W]`` of a lat-long grid: its cells' ``(2 pi du)
    (cos theta_lo - cos theta_hi)``."""
    if convention == DEFAULT_CONVENTION:
        return _solid_angle.latlong(height, width)
    cols, rows = CONVENTIONS[convention]
    lo_r, hi_r = _cells(height, rows)
    lo_c, hi_c = _cells(width, cols)
    band = np.cos(np.pi * lo_r) - np.cos(np.pi * hi_r)
    return band[:, None] * (2 * np.pi * (hi_c - lo_c))[None, :]


def _level_size(n: int, grid: str, level: int) -> int:
    if grid == "centred":
        return max(1, n >> level)
    return ((n - 1) >> level) + 1  # intervals halve: every other texel position (n - 1 even)


class LatLong(AbstractEnvMap):
    r"""The whole sphere on a ``[H, W, C]`` image by longitude and latitude.

    For a map-frame direction ``(x, y, z)``: ``s = u = atan2(x, -z) / (2 pi)`` wrapped to
    [0, 1) and ``t = v = acos(y) / pi``, so row 0 is at +Y (the zenith), ``u = 0`` is -Z,
    ``u = 1/4`` is +X, ``u = 1/2`` (the centre column) is +Z and ``u = 3/4`` is -X: the azimuth
    convention Mitsuba 3 and OpenEXR share.  Only where the texels sit on that (u, v) square
    differs between renderers; ``convention`` picks the grid:

    * ``"fresnelfit"`` (default; most HDRIs): texel centres at half-texel offsets,
      ``u = (j + 1/2) / W``, ``v = (i + 1/2) / H``; ``u`` wraps and ``v`` clamps (no filtering
      across the poles).
    * ``"mitsuba"`` (Mitsuba 3's ``envmap`` emitter): columns as above (``x = u W - 1/2``,
      periodic); rows on the poles, ``v = i / (H - 1)`` (``y = v (H - 1)``, clamped): row 0 is
      exactly +Y and row ``H - 1`` exactly -Y.
    * ``"openexr"`` (OpenEXR's ``ImfEnvmap`` lat-long): rows as Mitsuba's, and columns on the
      seam, ``u = j / (W - 1)`` (``x = u (W - 1)``): the first and last columns are the same
      longitude (-Z) and should hold equal pixels; a lookup at the seam itself reads the first.

    On the pole-aligned grids the first and last rows cover polar caps half a row high, and
    OpenEXR's first and last columns half a column each (see :meth:`solid_angles`); a one-texel
    axis of them sits at 1/2 (the equator, or ``u = 1/2``), with constant lookups along it, as
    OpenEXR reads a one-pixel axis.  Mip levels of the pole-aligned grids keep the poles (and
    OpenEXR's seam): a level has ``((n - 1) >> level) + 1`` texels along such an axis (every
    other texel position when ``n - 1`` is even) and averages the texels its cells cover.

    **Arguments:** ``image`` ``[H, W, C]`` (any real dtype, stored as float32, channels last);
    ``convention`` (keyword) one of :data:`CONVENTIONS`, ``"fresnelfit"`` by default;
    ``rotation`` (keyword) a 3x3 map-to-world rotation, identity by default.
    """

    levels: tuple[Float[Array, "1 H W C"], ...]
    rotation: Float[Array, "3 3"]
    convention: str = eqx.field(static=True)
    wrap_s: ClassVar[str] = "repeat"
    kind: ClassVar[str] = "latlong"

    def __init__(
        self, image: Float[ArrayLike, "H W C"], *, convention: str = "fresnelfit", rotation=None
    ):
        self.convention = check_convention(convention)
        self.levels = (_as_image(image, "image", 3)[None],)
        self.rotation = _as_rotation(rotation)

    @property
    def image(self) -> Float[Array, "H W C"]:
        return self.levels[0][0]

    @staticmethod
    def _to_texcoords(d):
        x, y, z = d[..., 0], d[..., 1], d[..., 2]
        # At the poles atan2(x, -z) is 0/0 with a NaN gradient: sanitise its inputs first.
        pole = (x == 0) & (z == 0)
        phi = jnp.arctan2(jnp.where(pole, 0.0, x), jnp.where(pole, -1.0, -z))
        u = jnp.mod(phi / (2 * math.pi), 1.0)
        v = jnp.arctan2(safe_sqrt(x * x + z * z), y) / math.pi
        return TexCoords(u, v, jnp.zeros(u.shape, jnp.int32))

    @staticmethod
    def _from_texcoords(s, t, layer):
        phi, theta = 2 * math.pi * s, math.pi * t
        st = jnp.sin(theta)
        return jnp.stack([st * jnp.sin(phi), jnp.cos(theta), -st * jnp.cos(phi)], axis=-1)

    @gridclassmethod
    def _solid_angles(cls, height, width, convention=DEFAULT_CONVENTION) -> np.ndarray:
        return _grid_solid_angles(height, width, check_convention(convention))[None]

    @gridclassmethod
    def _level_shape(cls, height, width, level, convention=DEFAULT_CONVENTION):
        cols, rows = CONVENTIONS[check_convention(convention)]
        return _level_size(height, rows, level), _level_size(width, cols, level)

    # ---- the per-instance grid -------------------------------------------------------------

    @property
    def _axes(self) -> tuple[str, str]:
        return CONVENTIONS[self.convention]

    def _grid(self, level: int, supersample: int = 1):
        if self.convention == DEFAULT_CONVENTION:
            return AbstractEnvMap._grid(self, level, supersample)
        h, w = self.levels[level].shape[1:3]
        cols, rows = self._axes
        k = supersample
        s = jnp.asarray(_sub_positions(w, cols, k, cols == "nodal"), jnp.float32)
        t = jnp.asarray(_sub_positions(h, rows, k, False), jnp.float32)
        shape = (1, h * k, w * k)
        return (
            jnp.broadcast_to(s[None, None, :], shape),
            jnp.broadcast_to(t[None, :, None], shape),
            jnp.zeros(shape, jnp.int32),
        )

    def texel_directions(self, level: int = 0) -> Float[Array, "L H W 3"]:
        d = AbstractEnvMap.texel_directions(self, level)
        h = self.levels[level].shape[1]
        if self.convention == DEFAULT_CONVENTION or h < 2:
            return d
        # The pole rows exactly at +-Y (sin(pi) is not 0 in float32).
        poles = _rows_times(jnp.asarray([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]), self.rotation.T)
        d = d.at[:, 0].set(jnp.broadcast_to(poles[0], d[:, 0].shape))
        return d.at[:, -1].set(jnp.broadcast_to(poles[1], d[:, -1].shape))

    def _sample_level(self, level, tc, filt):
        if self.convention == DEFAULT_CONVENTION:
            return AbstractEnvMap._sample_level(self, level, tc, filt)
        fn = _sampling.bilinear if filt == "linear" else _sampling.nearest
        h, w = self.levels[level].shape[1:3]
        cols, rows = self._axes
        wrap = "repeat" if cols == "centred" else "clamp"  # the seam column is stored twice
        return fn(
            self.levels[level], tc.layer, tc.s, tc.t, size=(h, w), wrap_s=wrap,
            grid_s=cols, grid_t=rows,
        )  # fmt: skip

    def _downsample(self, prev, weights, shape):
        if self.convention == DEFAULT_CONVENTION:
            return AbstractEnvMap._downsample(self, prev, weights, shape)
        cols, rows = self._axes
        h, w = shape
        solid = weights is not None
        wy = _axis_overlaps(h, prev.shape[1], rows, False, solid)
        wx = _axis_overlaps(w, prev.shape[2], cols, cols == "nodal", False)
        return _sampling.downsample(prev, weights, shape=shape, overlaps=(wy, wx))
