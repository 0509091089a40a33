r"""The exact Phong sum at fixed directions in frequency space (:class:`SpectralTable`).

Fitting an exponent looks up the same reflection directions ``r_n`` at every iteration; only
the exponent ``s`` changes.  :class:`~fresnelfit.prefilter.PhongTable` holds one term per
(direction, texel) pair, so its cost grows with the map.  This table's cost per evaluation is
``N (L + 1) (C + 1)`` for ``N`` directions and ``L`` bands, whatever the map's size
(Ramamoorthi and Hanrahan, "Frequency space environment map rendering", SIGGRAPH 2002).

**Why it is exact, not an approximation of the map.**  The definition
(:mod:`fresnelfit.prefilter`) is ``P_s(r) = N_s(r) / D_s(r)`` with
``N_s(r) = sum_i Omega_i L_i k_s(r . d_i)``, ``D_s(r) = sum_i Omega_i k_s(r . d_i)`` and the
zonal kernel ``k_s(t) = (s + 1) / (2 pi) max(0, t)^s`` (its factor cancels in the ratio).  Both
sums are zonal convolutions of *point* measures (a mass ``Omega_i L_i`` or ``Omega_i`` at each
texel's direction), and by the addition theorem and Funk-Hecke

    ``sum_i w_i k_s(r . d_i) = sum_l Lambda_l(s) a_l(r)``,
    ``a_l(r) = sum_m mu_lm Y_lm(r)``, ``mu_lm = sum_i w_i Y_lm(d_i)``,

with ``Lambda_l(s) = 2 pi int_0^1 k_s(t) P_l(t) dt`` (:func:`band_factors`:
``Lambda_0 = 1``, ``Lambda_1 = (s + 1) / (s + 2)``,
``Lambda_l = Lambda_(l-2) (s - l + 2) / (s + l + 1)``).  The SH coefficients ``mu_lm`` are those
of the texels themselves (sums over texels, not an interpolated map), so the only
approximation is stopping at band ``L``.

**The bound.**  Since ``|sum_m Y_lm(r) Y_lm(d)| = (2 l + 1) / (4 pi) |P_l(r . d)| <= (2 l + 1) /
(4 pi)``, stopping at ``L`` changes ``N`` by at most ``tau m`` and ``D`` by at most ``tau``,
where ``m = sum_i Omega_i |L_i| / (4 pi)`` is the map's mean absolute value and
``tau(s, L) = sum_(l > L) (2 l + 1) |Lambda_l(s)|`` (:func:`tail`).  With ``P' = N' / D'``
computed from the truncated sums, ``P' - P = (e_N - P e_D) / D'``, hence

    ``|P' - P| <= tau (m + |P'|) / (D' - tau)``

(``D' ~ 1``: the normalized lobe's discrete mass).  :func:`spectral_table` picks the smallest
``L`` that makes ``tau <= TRUNCATION_TOL`` for every exponent of the range it is made for, the
same share of the guarantee the fast method gives its truncation.  ``|Lambda_l|`` falls like
``exp(-l (l + 1) / (2 * s))`` for ``l < s`` and like ``l^-(s + 3/2)`` beyond (the lobe's kink at the
horizon), so ``L`` is about 20 at ``s = 10``, 60 at 100 and 200 at 1000, and grows again for
``s`` below 4 (392 at ``s = 3``): the route suits exponents from :data:`MIN_EXPONENT` to a
few thousand.  :meth:`SpectralTable.bound` evaluates the bound at any exponent, rounding
included.

**Rounding.**  The band sums are computed in float64 and stored in float32; an evaluation sums
``L + 1`` float32 products in groups of about ``sqrt(L)`` (each term meets at most
``g + (L + 1) / g`` roundings ``d``, whatever order the library adds in), so its rounding is
at most ``u sum_l (2 l + d + 8) |Lambda_l a_l|`` to first order (``u = 2^-24``: ``(2 l + 4) u``
for ``Lambda_l``'s float32 recurrence, ``u`` for storing ``a_l``, ``u`` for the product, ``2 u``
for the last addition and the division).  A bright texel (a sun) makes ``|a_l|`` as large as
``(2 l + 1) / (4 pi)`` of its mass at every band while the sum cancels to a small value away
from it, so the brightest texels (:data:`BRIGHT` at most: each holding more than
``1 / (4 L (s + 1))`` of the map's energy) are summed directly instead,
``sum_j Omega_j L_j k_s(r . d_j)`` from their float32 log cosines (as
:class:`~fresnelfit.prefilter.PhongTable` sums; a term's rounding is ``s |log c| u`` in the
exponent, 3 ``u`` for the exponential and products, and its group sum's depth), and only the
rest goes through the bands.  The ``2 l u`` of the recurrence dominates the bound at high
bands: on real probes it comes to 5e-6 to 3e-5 of the mean plus the value (:data:`QUOTED`),
while the errors measured against the definition stay below 5e-7.

**Directions.**  A lat-long map's rows share their polar angle, so its ``mu_lm`` come from one
Legendre table per row and one sum over each row's azimuths (``rows x L^2`` work, not
``texels x L^2``); the azimuths and polar angles are those of the map's float32 texel
directions (as the other methods sum), to within their last bit.  Other kinds are summed texel
by texel.
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import hashlib
import math
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import _programs, sh
from .._validate import check_memory
from ..envmap import AbstractEnvMap
from ._common import _check_exponent, _check_map, _lookup_rows, _traced_exponent
from ._fast import _convention, _local_grid

__all__ = [
    "BRIGHT",
    "KEEP",
    "MIN_EXPONENT",
    "QUOTED",
    "TRUNCATION_TOL",
    "SpectralTable",
    "band_factors",
    "bands_for",
    "spectral_table",
    "table_bytes",
    "tail",
]

#: The truncation's share of the bound (that of the fast method's truncation).
TRUNCATION_TOL = 0.25e-5
#: What :meth:`SpectralTable.bound` comes to on real probes with suns, as a fraction of the
#: map's mean plus the value, for exponents 8 to 2048 (at most 3e-5 measured; the errors
#: themselves at most 5e-7): quoted, and checked by the tests, not a theorem.
QUOTED = 5e-5
#: Below this exponent the bands needed grow quickly (392 at ``s = 3``): not served.
MIN_EXPONENT = 4.0
#: The most bright texels summed directly.
BRIGHT = 64
#: The most bands a table holds (``(L + 1)^2`` coefficients).
MAX_BANDS = 400
_U = 2.0**-24  # float32's unit roundoff
#: tail() sums |Lambda_l| this far (the larger beyond s = 8190, where the smaller would
#: not be past the bound's s + 2), then bounds the rest (see _tail_np).
_TAIL_BANDS = (1 << 13, 1 << 15)
_CHUNK_PAIRS = 1 << 23  # (direction or texel) x coefficient pairs per chunk of the float64 sums


# ---- band factors ---------------------------------------------------------------------------


def band_factors(exponent: Float[ArrayLike, ""], bands: int) -> Float[Array, " L"]:
    """``Lambda_l(s)`` for ``l = 0..bands`` (module docstring): the normalized Phong lobe's
    Funk-Hecke factors, by their two-term recurrence (differentiable in the exponent)."""
    bands = sh._check_bands(bands)
    s = jnp.asarray(exponent)
    dtype = jnp.result_type(s, jnp.float32)
    s = s.astype(dtype)
    l = jnp.arange(2, bands + 1, dtype=dtype)  # noqa: E741
    ratio = (s - l + 2) / (s + l + 1)
    first = jnp.stack([jnp.ones_like(s), (s + 1) / (s + 2)])
    # Lambda_l = Lambda_(l mod 2) * prod of the ratios of l's parity up to l.
    even = jnp.cumprod(ratio[0::2])
    odd = jnp.cumprod(ratio[1::2]) * first[1]
    out = jnp.zeros(bands + 1, dtype).at[:2].set(first[: bands + 1])
    out = out.at[2::2].set(even[: len(range(2, bands + 1, 2))])
    return out.at[3::2].set(odd[: len(range(3, bands + 1, 2))])


def _factors_np(s: float, bands: int) -> np.ndarray:
    """:func:`band_factors` in float64 NumPy (the two parities' running products)."""
    l = np.arange(bands + 1, dtype=np.float64)  # noqa: E741
    ratio = np.ones(bands + 1)
    ratio[2:] = (s - l[2:] + 2) / (s + l[2:] + 1)
    ratio[1] = (s + 1) / (s + 2)
    out = np.empty(bands + 1)
    out[0::2] = np.cumprod(ratio[0::2])
    out[1::2] = np.cumprod(ratio[1::2])
    return out


@functools.lru_cache(maxsize=256)
def _tail_np(s: float) -> np.ndarray:
    """``tau(s, L)`` for ``L = 0..K - 1`` in float64 (``K``, from :data:`_TAIL_BANDS`, beyond
    ``s + 2``): the sum of ``(2 l + 1) |Lambda_l|`` beyond ``L`` up to ``K``, plus a bound on
    the rest.  Past
    ``l > s + 2`` the ratio ``|Lambda_l / Lambda_(l-2)| = (l - s - 2) / (l + s + 1)`` is at
    most ``exp(-(2 s + 3) / (l + s + 1))``, so ``|Lambda_l| <= |Lambda_K| ((K + s + 3) /
    (l + s + 3))^(s + 3/2)`` for ``l > K`` of ``K``'s parity (the sum of the exponents against
    an integral), and with ``2 l + 1 <= 2 (l + s + 3)`` the terms beyond ``K`` of that parity
    sum to at most ``|Lambda_K| (K + s + 3)^2 / (s - 1/2)`` (an integral bound again,
    ``s > 1/2``); the code takes twice that with ``K + s + 1``, more whenever ``K + s > 4``."""
    k = _TAIL_BANDS[0] if s + 2 < _TAIL_BANDS[0] else _TAIL_BANDS[1]
    lam = np.abs(_factors_np(s, k + 1))
    terms = (2 * np.arange(k + 2) + 1) * lam
    rest = sum(2 * lam[j] * (j + s + 1) ** 2 / (s - 0.5) for j in (k, k + 1)) * 1.01
    suffix = np.cumsum(terms[::-1])[::-1]  # suffix[l] = sum_(j >= l) terms[j]
    # (1 + 1e-9): the float64 sums' own rounding, at most 32768 terms of 1.1e-16 each.
    return (suffix[1 : k + 1] - suffix[k] + rest) * (1 + 1e-9)


def tail(exponent: float, bands: int) -> float:
    """``tau(s, L) = sum_(l > L) (2 l + 1) |Lambda_l(s)|`` (module docstring), bounded above
    in float64: stopping at band ``L`` changes the lobe sums by at most ``tau`` of the map's
    mean absolute value (the numerator) and ``tau`` (the denominator)."""
    s = float(exponent)
    if not s > 0.5:
        raise ValueError(f"exponent must be > 0.5 for the band tail; got {exponent!r}")
    bands = sh._check_bands(bands)
    table = _tail_np(s)
    if bands >= len(table):
        raise ValueError(f"bands must be < {len(table)}; got {bands}")
    return float(table[bands])


def _grid(lo: float, hi: float) -> np.ndarray:
    """Exponents to check a range ``[lo, hi]`` at: 16 per factor of 2 (log-spaced), the
    integers in it (where the factors' parity structure changes) up to 256, and the ends."""
    n = max(2, int(16 * math.log2(hi / lo)) + 2)
    pts = np.geomspace(lo, hi, n)
    ints = np.arange(math.ceil(lo), math.floor(min(hi, 256.0)) + 1, dtype=np.float64)
    return np.unique(np.concatenate([pts, ints, [lo, hi]]))


@functools.lru_cache(maxsize=64)
def bands_for(lo: float, hi: float | None = None, tol: float = TRUNCATION_TOL) -> int:
    """The smallest band ``L`` with ``tau(s, L) <= tol`` at the exponents ``s`` of ``[lo, hi]``
    (checked on a grid of them: 16 per octave and every integer; :meth:`SpectralTable.bound`
    evaluates the bound at the exponent actually used)."""
    hi = lo if hi is None else hi
    if not (MIN_EXPONENT <= lo <= hi):
        raise ValueError(
            f"the exponent range must satisfy {MIN_EXPONENT:g} <= lo <= hi; got [{lo}, {hi}]"
        )
    need = 0
    for s in _grid(float(lo), float(hi)):
        t = _tail_np(float(s))
        need = max(need, int(np.argmax(t <= tol)) if (t <= tol).any() else len(t))
    return need


def table_bytes(n: int, bands: int, channels: int) -> float:
    """The memory a :func:`spectral_table` of ``n`` directions to band ``bands`` holds (its
    band sums and bright texels' log cosines, float32) and works in (one float64 chunk)."""
    return 4.0 * n * ((bands + 1) * (channels + 1) + BRIGHT) + 8.0 * _CHUNK_PAIRS * (channels + 2)


# ---- the table ------------------------------------------------------------------------------


class SpectralTable(eqx.Module):
    """The exact Phong sum at fixed lookup directions for the exponents of a range, in
    frequency space (module docstring); made by :func:`spectral_table`.

    ``table(s)`` is ``[*shape, C]``, differentiable in ``s``; ``table.bound(s)`` the bound on
    its error against the definition evaluated exactly, ``[*shape, C]``.  ``lo``/``hi``: the
    exponents the band count was chosen for (outside them the bound grows:
    :meth:`bound` says by how much).
    """

    bands: Float[Array, "N C1 G"]  # a_l(r_n) of [Omega L_rest, Omega], zero-padded (float32)
    logc: Float[Array, "N S"]  # log cosines to the bright texels (-1e30: below the horizon)
    bright: Float[Array, "S C"]  # Omega L of the bright texels (zero-padded)
    mean_rest: Float[Array, " C"]  # sum_(rest) Omega |L| / (4 pi) per channel
    num_bands: int = eqx.field(static=True)
    lo: float = eqx.field(static=True)
    hi: float = eqx.field(static=True)
    shape: tuple[int, ...] = eqx.field(static=True)

    def __call__(self, exponent: Float[ArrayLike, ""]) -> Float[Array, "*shape C"]:
        _check_exponent(exponent)
        return _values(self, _traced_exponent(exponent)).reshape(*self.shape, -1)

    def bound(self, exponent: float) -> Float[Array, "*shape C"]:
        """The bound on ``|table(s) - P_s|`` per lookup and channel: the truncation
        ``tau (m + |P'|) / (D' - tau)`` with the rounding of the evaluation added to both
        sums (module docstring); ``inf`` where the denominator is not bounded away from 0."""
        _check_exponent(exponent)
        tau = tail(float(exponent), self.num_bands)
        num, den, (rn, rd) = _rounding(self, jnp.float32(exponent))
        p = num / den[:, None]
        e_n = tau * self.mean_rest + rn
        e_d = tau + rd
        low = den - e_d
        out = jnp.where(low[:, None] > 0, (e_n + jnp.abs(p) * e_d[:, None]) / low[:, None], jnp.inf)
        return out.reshape(*self.shape, -1)


def _group(n: int) -> int:
    """Terms per partial sum of a sum of ``n`` (about ``sqrt(n)``, a multiple of 8): each
    term then meets at most ``group + n / group`` roundings, whatever order the library adds
    a partial sum's terms and the partial sums in."""
    return 8 * max(1, round(math.sqrt(n) / 8))


def _padded(n: int) -> int:
    return -(-n // _group(n)) * _group(n)


def _grouped_dot(x, y, length: int):
    """``x @ y`` for ``x [R, P]`` and a vector ``y [P]`` (``P`` a multiple of
    ``_group(length)``), summed in groups of that many terms, then the groups' partial sums:
    ``[R]``.  (Written as a reshape before the product: XLA's CPU backend runs other forms of
    it 10x slower.)"""
    g = _group(length)
    r, p = x.shape
    return (x.reshape(r, p // g, g) * y.reshape(1, p // g, g)).sum(-1).sum(-1)


def _depth(n: int) -> int:
    """The most roundings a term of :func:`_grouped_dot` of ``n`` terms meets."""
    g = _group(n)
    return g + -(-n // g)


@_programs.jit
def _values(table: SpectralTable, s):
    arrays = jax.lax.stop_gradient((table.bands, table.logc, table.bright))
    return _ratio(table.num_bands, *arrays, s)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _ratio(bands: int, a, logc, bright, s):
    num, den = _sums(bands, a, logc, bright, s, band_factors(s, bands))
    return num / den[:, None]


@_ratio.defjvp
def _ratio_jvp(bands, primals, tangents):
    # Only s has a tangent (the table's arrays enter stop_gradient-ed).  dP/ds is computed
    # once, from the band factors' derivative and the bright texels' w (1 / (s + 1) + log c),
    # so a Jacobian over several parameters (forward mode: a batch of tangents) costs one
    # more pass over the table, not one per parameter.
    a, logc, bright, s = primals
    lam, dlam = jax.jvp(lambda x: band_factors(x, bands), (s,), (jnp.ones_like(s),))
    num, den = _sums(bands, a, logc, bright, s, lam)
    dnum, dden = _sums(bands, a, logc, bright, s, dlam, derivative=True)
    p = num / den[:, None]
    return p, (dnum - p * dden[:, None]) / den[:, None] * tangents[3]


def _weights(logc, s):
    """The bright texels' lobe weights ``(s + 1) / (2 pi) c^s`` ``[N, S]`` (0 below the
    horizon, where ``logc`` is -1e30)."""
    return (s + 1) / (2 * jnp.pi) * jnp.exp(s * logc)


def _direct(w, bright):
    """``sum_j w_j bright_j`` per channel, in groups (:func:`_grouped_dot`): ``[N, C]``."""
    count = w.shape[1]
    if not count:
        return jnp.zeros((w.shape[0], bright.shape[1]), w.dtype)
    return jnp.stack([_grouped_dot(w, b, count) for b in bright.T], axis=-1)


def _sums(bands: int, a, logc, bright, s, lam, derivative: bool = False):
    """The numerator ``[N, C]`` and denominator ``[N]`` at exponent ``s`` from the band
    factors ``lam`` (or their derivatives in ``s``, with ``derivative``: then the bright
    texels' weights are differentiated too)."""
    n, j, padded = a.shape
    lam = jnp.pad(lam, (0, padded - bands - 1))
    sums = _grouped_dot(a.reshape(n * j, padded), lam, bands + 1).reshape(n, j)
    w = _weights(logc, s)
    if derivative:
        w = w * (1 / (s + 1) + logc)  # 0 below the horizon: w is exactly 0 there
    return sums[:, :-1] + _direct(w, bright), sums[:, -1]


@_programs.jit
def _rounding(table: SpectralTable, s):
    """``(num, den, (e_num, e_den))``: the sums :func:`_values` divides and bounds on their
    float32 rounding (module docstring, "Rounding")."""
    bands = table.num_bands
    a, logc, bright = jax.lax.stop_gradient((table.bands, table.logc, table.bright))
    lam = band_factors(s, bands)
    num, den = _sums(bands, a, logc, bright, s, lam)
    # Per band term: (2 l + 4) u for Lambda_l (l / 2 ratios of 3 roundings each and l / 2
    # products; Lambda_1's ratio for the odd ones), u for storing a_l, u for the product,
    # the grouped sum's depth, and 2 u for adding the direct part and dividing (first order
    # in u throughout).
    l = jnp.arange(bands + 1, dtype=jnp.float32)  # noqa: E741
    weight = _U * (2 * l + _depth(bands + 1) + 8)
    mag = jnp.einsum("njl,l->nj", jnp.abs(a[:, :, : bands + 1]), weight * jnp.abs(lam))
    # A bright texel's term: logc is float32 (u relative: s |logc| u in the exponent), exp
    # and the products 3 u, the grouped sum its depth.
    w = _weights(logc, s)
    direct = _direct(w, bright)
    depth = _depth(logc.shape[1]) + 3 if logc.shape[1] else 0
    mag_direct = _U * (_direct(w * (s * jnp.abs(logc)), bright) + depth * direct)
    return num, den, (mag[:, :-1] + mag_direct, mag[:, -1])


def _latlong_rows(local: np.ndarray, layers: int, h: int, w: int):
    """``(perm, z, phi)`` when a single-layer grid's rows share a coordinate (the polar one):
    ``perm`` the axis order that makes it the third, ``z [h]`` its value per row (the mean
    of the row's float32 directions), ``phi [h, w]`` the azimuths; else None."""
    if layers != 1:
        return None
    d = local.reshape(h, w, 3).astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    for axis in range(3):
        spread = np.ptp(d[..., axis], axis=1).max()
        if spread <= 1e-6:
            perm = [a for a in range(3) if a != axis] + [axis]
            # (an odd permutation is a reflection: harmless, the kernel is zonal)
            dp = d[..., perm]
            return perm, dp[..., 2].mean(axis=1), np.arctan2(dp[..., 1], dp[..., 0])
    return None


def _real_basis64(dirs: np.ndarray, bands: int) -> np.ndarray:
    """The real SH basis of :mod:`fresnelfit.sh` in float64 at unit ``dirs [n, 3]``."""
    with jax.enable_x64(True):
        return np.asarray(_basis64(jnp.asarray(dirs, jnp.float64), bands))


@_programs.jit
def _basis64(d, bands: int):
    return sh._basis(d, bands)


@_programs.jit
def _ring_sums(phi, weights, bands: int):
    """``sum_j w_rj cos(m phi_rj)`` and ``sin`` for every row ``r`` and ``m = 0..bands``:
    ``[h, L + 1, J]`` each (float64; ``cos, sin (m phi)`` by turning ``e^(i phi)`` m times,
    whose rounding, ``m`` float64 roundings, is far below float32's)."""
    c1, s1 = jnp.cos(phi), jnp.sin(phi)

    def turn(carry, _):
        c, s = carry
        sums = (jnp.einsum("hw,hwj->hj", c, weights), jnp.einsum("hw,hwj->hj", s, weights))
        return (c * c1 - s * s1, s * c1 + c * s1), sums

    start = (jnp.ones_like(phi), jnp.zeros_like(phi))
    _, (cs, sn) = jax.lax.scan(turn, start, None, bands + 1)
    return jnp.moveaxis(cs, 0, 1), jnp.moveaxis(sn, 0, 1)


def _coefficients(envmap, local, weights: np.ndarray, bands: int, rows) -> np.ndarray:
    """``mu [K, J]`` of the point measures ``weights [T, J]`` at the map's texels ``local``
    (float64); ``rows`` is :func:`_latlong_rows` of the grid."""
    h, w = envmap.resolution
    k = (bands + 1) ** 2
    if rows is not None:
        _, z, phi = rows
        st = np.sqrt(np.maximum(0.0, 1 - z * z))
        # The basis at azimuth 0 holds sqrt(2) N_l^|m| sin^|m| for m >= 0 (0 for m < 0); each
        # row's azimuth sums give cos(m phi) for m >= 0 and sin(|m| phi) for m < 0.
        legendre = _real_basis64(np.stack([st, np.zeros_like(z), z], axis=-1), bands)  # [h, K]
        with jax.enable_x64(True):
            cs, sn = (np.asarray(x) for x in _ring_sums(phi, weights.reshape(h, w, -1), bands))
        out = np.zeros((k, weights.shape[1]))
        l_of = np.arange(bands + 1)
        for order in range(bands + 1):  # mu_(l, +-order) for l = order..L: two small products
            ls = l_of[order:]
            col = legendre[:, ls * (ls + 1) + order]  # [h, L - order + 1]
            out[ls * (ls + 1) + order] = col.T @ cs[:, order]
            if order:
                out[ls * (ls + 1) - order] = col.T @ sn[:, order]
        return out
    d = local.astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    keep = np.asarray(envmap._solid_angles(h, w)).reshape(-1) > 0  # a disk's inside
    d, weights = d[keep], weights[keep]
    out = np.zeros((k, weights.shape[1]))
    step = max(64, _CHUNK_PAIRS // k)
    for i in range(0, d.shape[0], step):
        out += _real_basis64(d[i : i + step], bands).T @ weights[i : i + step]
    return out


def _band_sums(r: np.ndarray, mu: np.ndarray, bands: int) -> np.ndarray:
    """``a_l(r_n) = sum_m mu_lm Y_lm(r_n)``: ``[N, J, L + 1]`` float32 (float64 sums), in
    chunks of :func:`_chunk` directions shared between :func:`_workers` threads."""
    n = r.shape[0]
    flat_l = np.repeat(np.arange(bands + 1), 2 * np.arange(bands + 1) + 1)
    flat_m = np.concatenate([np.arange(-b, b + 1) for b in range(bands + 1)])
    # mu by (l, |m|) for the cos and sin parts, with the basis's sqrt(2) for m != 0.
    mu_c = np.zeros((bands + 1, bands + 1, mu.shape[1]))
    mu_s = np.zeros_like(mu_c)
    pos = flat_m >= 0
    factor = np.where(flat_m[pos] == 0, 1.0, math.sqrt(2))[:, None]
    mu_c[flat_l[pos], flat_m[pos]] = mu[pos] * factor
    neg = flat_m < 0
    mu_s[flat_l[neg], -flat_m[neg]] = mu[neg] * math.sqrt(2)
    step = min(n, _chunk(bands))
    pad = np.concatenate([r, np.tile(r[:1], (-n % step, 1))])  # one shape: one compilation
    out = np.empty((pad.shape[0], mu.shape[1], bands + 1), np.float32)
    with jax.enable_x64(True):
        mc, ms = jnp.asarray(mu_c), jnp.asarray(mu_s)

        def one(i):
            with jax.enable_x64(True):  # (the flag is per thread)
                out[i : i + step] = np.asarray(_band_sums64(jnp.asarray(pad[i : i + step]), mc, ms))

        starts = range(0, pad.shape[0], step)
        one(starts[0])  # compiled once, before the threads share it
        with concurrent.futures.ThreadPoolExecutor(_workers()) as pool:
            list(pool.map(one, starts[1:]))
    return out[:n]


def _chunk(bands: int) -> int:
    """Directions per call of :func:`_band_sums64`: its ``[n, L + 1]`` float64 working arrays
    about 1 MiB each (cache-sized: larger chunks run 2 to 3 times slower on CPUs)."""
    return int(np.clip((1 << 17) // (bands + 1) // 64 * 64, 64, 4096))


def _workers() -> int:
    """Threads for the chunks (each chunk's program runs on one core)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


#: Bands per block of :func:`_band_sums64`'s recurrence.
_BLOCK = 32


@_programs.jit
def _band_sums64(d, mu_c, mu_s):
    """:func:`_band_sums` of one chunk in float64: :mod:`fresnelfit.sh`'s recurrence in
    ``l`` for every order at once, each band's sum over ``m`` taken as it is made (two
    ``[n, M] x [M, J]`` products), so the ``[n, (L + 1)^2]`` basis is never held.  The bands
    go in blocks of :data:`_BLOCK`, each over the orders ``m`` its bands have (``M`` = the
    block's last band + 1): half the work of carrying all ``L + 1`` orders throughout."""
    bands = mu_c.shape[0] - 1
    a, b, n_mm, *_ = (np.asarray(t) for t in sh._recurrence(bands))
    x, y, z = d[:, 0], d[:, 1], d[:, 2]

    def power(carry, _):  # Re, Im of (x + i y)^m
        c, s = carry
        return (x * c - y * s, x * s + y * c), (c, s)

    _, (cs, sn) = jax.lax.scan(power, (jnp.ones_like(x), jnp.zeros_like(x)), None, bands + 1)
    cs, sn = cs.T, sn.T  # [n, L + 1]
    prev2 = prev = jnp.zeros((d.shape[0], 0), d.dtype)
    sums = []
    for first in range(0, bands + 1, _BLOCK):
        end = min(bands + 1, first + _BLOCK)  # bands first..end-1 have orders 0..end-1
        # (orders the previous block did not carry start at 0: N_l^m = 0 for l < m)
        prev2, prev = (jnp.pad(p, ((0, 0), (0, end - p.shape[1]))) for p in (prev2, prev))
        orders, start = jnp.arange(end), jnp.asarray(n_mm[:end])
        c_m, s_m = cs[:, :end], sn[:, :end]

        def band(carry, xs, orders=orders, start=start, c_m=c_m, s_m=s_m):
            p2, p1 = carry
            a_l, b_l, l, mc, ms = xs  # noqa: E741
            cur = a_l * (z[:, None] * p1 - b_l * p2)
            cur = jnp.where(orders < l, cur, jnp.where(orders == l, start, 0.0))
            return (p1, cur), (cur * c_m) @ mc + (cur * s_m) @ ms

        xs = (
            jnp.asarray(a[first:end, :end]),
            jnp.asarray(b[first:end, :end]),
            jnp.arange(first, end),
            mu_c[first:end, :end],
            mu_s[first:end, :end],
        )
        (prev2, prev), block = jax.lax.scan(band, (prev2, prev), xs)  # [bands, n, J]
        sums.append(block)
    return jnp.transpose(jnp.concatenate(sums), (1, 2, 0))


def spectral_table(
    envmap: AbstractEnvMap,
    directions: Float[ArrayLike, "*batch 3"],
    lo: float,
    hi: float | None = None,
) -> SpectralTable:
    """The :class:`SpectralTable` of ``envmap`` at the lookup ``directions``, with the bands
    the exponents ``[lo, hi]`` need (:func:`bands_for`; ``hi`` defaults to ``lo``).

    **Raises** ``ValueError`` for a range below :data:`MIN_EXPONENT` or one needing more than
    :data:`MAX_BANDS` bands (use :class:`~fresnelfit.prefilter.PhongTable` or the fast method
    there), :class:`~fresnelfit._validate.RequestTooLargeError` when the table would not fit in
    memory."""
    _check_map(envmap)
    hi = float(lo if hi is None else hi)
    lo = float(lo)
    _check_exponent(lo, "lo")
    _check_exponent(hi, "hi")
    bands = bands_for(lo, hi)
    if bands > MAX_BANDS:
        raise ValueError(
            f"exponents [{lo:g}, {hi:g}] need {bands} bands, more than {MAX_BANDS}: the "
            "frequency-space table does not serve them"
        )
    shape = tuple(np.shape(directions)[:-1])
    r32 = np.asarray(_lookup_rows(directions))
    texels = np.asarray(envmap.levels[0])
    key = _key(envmap, texels, r32, shape, lo, hi)
    if key in _KEPT:
        _KEPT.move_to_end(key)
        return _KEPT[key]
    r = r32.astype(np.float64)
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    n = r.shape[0]

    layers, local, omega = _local_grid(type(envmap), tuple(envmap.resolution), _convention(envmap))
    radiance = texels.astype(np.float64).reshape(-1, envmap.channels)
    c = envmap.channels
    check_memory(table_bytes(n, bands, c), f"a spectral table of {n} directions to band {bands}")
    mass = omega[:, None] * np.abs(radiance)  # [T, C]
    total = mass.sum(axis=0)
    # The bright texels: the largest shares of the map's energy above 1 / (4 L (hi + 1)).
    share = (mass / np.where(total > 0, total, 1)).max(axis=1)
    order = np.argsort(-share, kind="stable")[:BRIGHT]
    bright = order[share[order] > 1.0 / (4 * max(bands, 1) * (hi + 1))]
    rest = np.ones(len(omega), bool)
    rest[bright] = False
    weights = np.concatenate([omega[:, None] * radiance * rest[:, None], omega[:, None]], axis=1)

    rows = _latlong_rows(local, layers, *envmap.resolution)
    rot = np.asarray(envmap.rotation, np.float64)
    r_local = r @ rot  # rotation.T @ r, row-wise
    if rows is not None:
        r_local = r_local[:, rows[0]]
    mu = _coefficients(envmap, local, weights, bands, rows)
    a = _band_sums(r_local, mu, bands)
    a = np.pad(a, ((0, 0), (0, 0), (0, _padded(bands + 1) - bands - 1)))

    d = local[bright].astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    cos = (r @ rot) @ d.T  # both in the map frame
    logc = np.where(cos > 0, np.log(np.where(cos > 0, cos, 1.0)), -1e30).astype(np.float32)
    mean_rest = (mass * rest[:, None]).sum(axis=0) / (4 * np.pi)
    extra = _padded(len(bright)) - len(bright) if len(bright) else 0
    logc = np.pad(logc, ((0, 0), (0, extra)), constant_values=-1e30)
    mass_bright = np.pad(omega[bright, None] * radiance[bright], ((0, extra), (0, 0)))
    table = SpectralTable(
        jnp.asarray(a),
        jnp.asarray(logc),
        jnp.asarray(mass_bright, jnp.float32),
        jnp.asarray(mean_rest, jnp.float32),
        bands,
        lo,
        hi,
        shape,
    )
    _KEPT[key] = table
    while len(_KEPT) > KEEP:
        _KEPT.popitem(last=False)
    return table


#: How many tables :func:`spectral_table` keeps in the process, the most recent first: a fit
#: run again on the same views and map from the same start (another solver, other free
#: parameters, a notebook cell re-run) reuses its table instead of making it again.  Each is
#: ``table_bytes`` large (78 MB for 47k lookups at 98 bands); 0 keeps none.
KEEP = 2
_KEPT: collections.OrderedDict = collections.OrderedDict()


def _key(envmap, texels: np.ndarray, r: np.ndarray, shape, lo: float, hi: float) -> tuple:
    """What a table depends on: the map's kind, grid, rotation and texels, the lookups (as
    float32, bit for bit) and the exponent range; texels and lookups by a BLAKE2 digest."""
    digest = hashlib.blake2b(digest_size=16)
    for x in (texels, np.asarray(envmap.rotation), r):
        x = np.ascontiguousarray(x)
        digest.update(str((x.dtype, x.shape)).encode())
        digest.update(x.tobytes())
    grid = (type(envmap).__qualname__, tuple(envmap.resolution), _convention(envmap))
    return grid, shape, lo, hi, digest.hexdigest()
