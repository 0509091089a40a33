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

**Making it** (:mod:`fresnelfit.prefilter._spectral_sums`) costs the map's coefficients
(``rows x L^2`` for a lat-long map) once per map and range, and about ``N L^2 / 2`` float64
terms for the band sums: the recurrence runs in blocks of bands over only the orders they
have, in cache-sized chunks, one thread per core.  :func:`prepare` starts the map's part on
another thread before the directions are known (a fit rasterizes its views meanwhile).
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import hashlib
import math
import threading
from typing import NamedTuple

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
from ._spectral_sums import _CHUNK_PAIRS, _band_sums, _coefficients, _latlong_rows, _warm_band_sums

__all__ = [
    "BRIGHT",
    "KEEP",
    "MIN_EXPONENT",
    "QUOTED",
    "TRUNCATION_TOL",
    "SpectralTable",
    "band_factors",
    "bands_for",
    "prepare",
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


def _check_range(lo, hi) -> tuple[float, float, int]:
    """``(lo, hi, bands)`` of a table's exponent range, or ``ValueError``."""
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
    return lo, hi, bands


class _MapPart(NamedTuple):
    """What a table takes from the map alone (its range fixes the bands and the bright
    texels): the rest's coefficients, the bright texels, and the frame the lookups go to."""

    bands: int
    mu: np.ndarray  # [K, C + 1] float64: the rest's Omega L and every texel's Omega
    bright_dirs: np.ndarray  # [S, 3] float64 unit, map frame
    bright_mass: np.ndarray  # [S padded, C] float64 Omega L
    mean_rest: np.ndarray  # [C]
    rot: np.ndarray  # [3, 3]
    perm: list | None  # the axis order of a lat-long grid's rows (None: texel by texel)


def _map_part(envmap: AbstractEnvMap, texels: np.ndarray, lo: float, hi: float, bands: int):
    layers, local, omega = _local_grid(type(envmap), tuple(envmap.resolution), _convention(envmap))
    radiance = texels.astype(np.float64).reshape(-1, envmap.channels)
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
    mu = _coefficients(envmap, local, weights, bands, rows)
    d = local[bright].astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    extra = _padded(len(bright)) - len(bright) if len(bright) else 0
    mass_bright = np.pad(omega[bright, None] * radiance[bright], ((0, extra), (0, 0)))
    mean_rest = (mass * rest[:, None]).sum(axis=0) / (4 * np.pi)
    rot = np.asarray(envmap.rotation, np.float64)
    return _MapPart(bands, mu, d, mass_bright, mean_rest, rot, None if rows is None else rows[0])


def _map_key(envmap: AbstractEnvMap, texels: np.ndarray, lo: float, hi: float) -> tuple:
    """What a table's map part depends on: the map's kind, grid, rotation and texels (by a
    digest) and the exponent range; a table's key adds its lookups (float32, bit for bit)."""
    grid = (type(envmap).__qualname__, tuple(envmap.resolution), _convention(envmap))
    return grid, lo, hi, _digest(texels, np.asarray(envmap.rotation))


def _part_of(envmap, texels, lo, hi, bands, key) -> _MapPart:
    """The map's part for ``[lo, hi]`` (its :func:`_map_key` ``key``): the one
    :func:`prepare` is making or made, else made now (and kept: :data:`KEEP`)."""
    with _PARTS_LOCK:
        future = _PARTS.get(key)
        if future is None:
            future = concurrent.futures.Future()
            _PARTS[key] = future
            mine = True
        else:
            _PARTS.move_to_end(key)
            mine = False
        while len(_PARTS) > KEEP:
            _PARTS.popitem(last=False)
    if mine:
        _fill(future, key, envmap, texels, lo, hi, bands)
    return future.result()


def _fill(future, key, envmap, texels, lo, hi, bands) -> None:
    try:
        part = _map_part(envmap, texels, lo, hi, bands)
    except BaseException as e:  # a failed part is not kept: the next call tries again
        with _PARTS_LOCK:
            if _PARTS.get(key) is future:
                del _PARTS[key]
        future.set_exception(e)
        return
    future.set_result(part)
    try:
        _warm_band_sums(bands, envmap.channels)
    except Exception:  # only a head start: the call compiles (and fails) itself
        pass


def prepare(envmap: AbstractEnvMap, lo: float, hi: float | None = None) -> None:
    """Start making, on another thread, what a :func:`spectral_table` of ``envmap`` for the
    exponents ``[lo, hi]`` takes from the map alone (its coefficients, its bright texels, the
    compiled band sums), and return at once: the call of :func:`spectral_table` that follows
    (once the directions are known: a fit rasterizes its views meanwhile) waits for it or
    finds it made.  Raises what :func:`spectral_table` raises for the range; an error of
    the work itself is raised by that call."""
    _check_map(envmap)
    lo, hi, bands = _check_range(lo, hi)
    texels = np.asarray(envmap.levels[0])
    key = _map_key(envmap, texels, lo, hi)
    with _PARTS_LOCK:
        if key in _PARTS:
            return
        future = concurrent.futures.Future()
        _PARTS[key] = future
        while len(_PARTS) > KEEP:
            _PARTS.popitem(last=False)
    _WORKER.submit(_fill, future, key, envmap, texels, lo, hi, bands)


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
    lo, hi, bands = _check_range(lo, hi)
    shape = tuple(np.shape(directions)[:-1])
    r32 = np.asarray(_lookup_rows(directions))
    texels = np.asarray(envmap.levels[0])
    map_key = _map_key(envmap, texels, lo, hi)
    key = (map_key, shape, _digest(r32))
    if key in _KEPT:
        _KEPT.move_to_end(key)
        return _KEPT[key]
    n = r32.shape[0]
    c = envmap.channels
    check_memory(table_bytes(n, bands, c), f"a spectral table of {n} directions to band {bands}")
    part = _part_of(envmap, texels, lo, hi, bands, map_key)
    r = r32.astype(np.float64)
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    r_local = r @ part.rot  # rotation.T @ r, row-wise: the map's frame
    cos = r_local @ part.bright_dirs.T
    logc = np.where(cos > 0, np.log(np.where(cos > 0, cos, 1.0)), -1e30).astype(np.float32)
    extra = part.bright_mass.shape[0] - part.bright_dirs.shape[0]
    logc = np.pad(logc, ((0, 0), (0, extra)), constant_values=-1e30)
    if part.perm is not None:
        r_local = r_local[:, part.perm]
    a = _band_sums(r_local, part.mu, bands)
    a = np.pad(a, ((0, 0), (0, 0), (0, _padded(bands + 1) - bands - 1)))
    table = SpectralTable(
        jnp.asarray(a),
        jnp.asarray(logc),
        jnp.asarray(part.bright_mass, jnp.float32),
        jnp.asarray(part.mean_rest, jnp.float32),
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
#: The maps' parts (:func:`prepare`), as many as :data:`KEEP`: futures, done or not.
_PARTS: collections.OrderedDict = collections.OrderedDict()
_PARTS_LOCK = threading.Lock()
_WORKER = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="fresnelfit-spectral")


def _digest(*arrays) -> str:
    """A BLAKE2 digest of arrays' dtypes, shapes and bytes."""
    digest = hashlib.blake2b(digest_size=16)
    for x in arrays:
        x = np.ascontiguousarray(x)
        digest.update(str((x.dtype, x.shape)).encode())
        digest.update(x.tobytes())
    return digest.hexdigest()
