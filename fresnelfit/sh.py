r"""Real spherical harmonics: basis, projection of environment maps, evaluation, convolution.

**Convention.** Real, orthonormal spherical harmonics over the unit sphere of the frame's
directions ``(x, y, z)``, with the polar axis **+z** (as in Ramamoorthi and Hanrahan 2001, and
Sloan's "Stupid Spherical Harmonics Tricks"), no Condon-Shortley phase, and the flat index
``i = l (l + 1) + m`` for band ``l`` and order ``-l <= m <= l``:

``Y_00 = 0.282095``; ``Y_1,-1 = 0.488603 y``, ``Y_10 = 0.488603 z``, ``Y_11 = 0.488603 x``;
``Y_2,-2 = 1.092548 xy``, ``Y_2,-1 = 1.092548 yz``, ``Y_20 = 0.315392 (3 z^2 - 1)``,
``Y_21 = 1.092548 xz``, ``Y_22 = 0.546274 (x^2 - y^2)``.

In general ``Y_l0 = N_l^0(z)``, ``Y_lm = sqrt(2) N_l^m(z) Re((x + i y)^m)`` and
``Y_l,-m = sqrt(2) N_l^m(z) Im((x + i y)^m)`` for ``m > 0``, where ``N_l^m`` is the normalized
associated Legendre function divided by ``sin^m(theta)``.  It is computed with the standard
normalized three-term recurrences (no factorials, no powers of ``sin``), which stay accurate in
float32 to high bands (checked against mpmath to band 16 in the tests), and ``(x + i y)^m`` by
complex multiplication, so the basis is a polynomial in the direction: smooth everywhere, poles
included, and differentiable.

Everything takes and returns JAX arrays, works under ``jit``/``vmap``/``grad``, and computes in
float32 unless given float64 (with ``jax_enable_x64``).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _programs
from ._numerics import float_dtype
from ._validate import check_directions, check_memory

__all__ = [
    "RH_CONSTANTS",
    "basis",
    "clamped_cosine_factors",
    "convolve",
    "evaluate",
    "index",
    "irradiance_coefficients",
    "irradiance_matrix",
    "irradiance_quadratic",
    "num_coefficients",
    "project",
]

#: Ramamoorthi and Hanrahan's constants c1..c5 of the irradiance quadratic form (eq. 12).
RH_CONSTANTS = (0.429043, 0.511664, 0.743125, 0.886227, 0.247708)


def _check_bands(bands) -> int:
    if isinstance(bands, bool) or not isinstance(bands, int | np.integer) or bands < 0:
        raise ValueError(
            f"bands must be a non-negative integer (the highest band L); got {bands!r}"
        )
    return int(bands)


def num_coefficients(bands: int) -> int:
    """``(L + 1)^2``: the number of coefficients up to and including band ``L``."""
    return (_check_bands(bands) + 1) ** 2


def index(l: int, m: int) -> int:  # noqa: E741 (l is the conventional name of the band)
    """The flat index ``l (l + 1) + m`` of ``Y_lm``."""
    if not (isinstance(l, int) and isinstance(m, int) and l >= 0 and -l <= m <= l):
        raise ValueError(f"need integers l >= 0 and -l <= m <= l; got l={l!r}, m={m!r}")
    return l * (l + 1) + m


def _bands_of(n: int) -> int:
    bands = math.isqrt(n) - 1
    if (bands + 1) ** 2 != n:
        raise ValueError(
            f"the coefficient axis must have (L + 1)^2 entries (1, 4, 9, 16, ...); got {n}"
        )
    return bands


def basis(directions: Float[ArrayLike, "*batch 3"], bands: int) -> Float[Array, "*batch K"]:
    """All real SH ``Y_i(d)`` up to band ``bands`` in directions ``d``: ``[..., (L + 1)^2]``.

    As in :meth:`fresnelfit.envmap.AbstractEnvMap.sample`, non-unit directions are normalized
    first (the basis is the polynomial of the module docstring evaluated on the unit sphere),
    and zero, NaN or infinite concrete directions raise ``ValueError``; under ``jit`` a zero
    direction gives the basis at the origin of the polynomial (only ``Y_00`` non-zero) and NaN
    gives NaN.
    """
    bands = _check_bands(bands)
    check_directions(directions)
    shape = np.shape(directions)
    # The stacked basis and about two live temporaries of it, in float32 at least.
    check_memory(
        3 * 4 * math.prod(shape[:-1]) * (bands + 1) ** 2,
        f"the SH basis to band {bands} at {math.prod(shape[:-1])} directions",
        hint="use fewer bands (or fewer directions per call)",
    )
    return _unit_basis(jnp.asarray(directions).astype(float_dtype(directions)), bands)


@_programs.jit
def _unit_basis(d, bands: int):
    # One compiled program per shape and band count (its scans, dispatched eagerly, would
    # each be compiled on their own).
    n2 = jnp.sum(d * d, axis=-1, keepdims=True)
    d = jnp.where(n2 > 0, d * jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1)), 0)
    return _basis(d, bands)


@functools.lru_cache(maxsize=8)
def _recurrence(bands: int):
    """Float64 tables of the normalized recurrences, all orders ``m`` at once: ``a[l, m]`` and
    ``b[l, m]`` (``N_l^m = a (z N_(l-1)^m - b N_(l-2)^m)`` for ``l > m``; ``b = 0`` at
    ``l = m + 1``), ``N_m^m`` (``n_mm[m]``), and the flat index ``l (l + 1) + m`` of each
    coefficient as (row ``l (L + 1) + |m|`` of the tabulated ``N_l^|m|``, column of
    ``[Re, Im] (x + i y)^|m|``, factor ``1`` or ``sqrt(2)``)."""
    n = bands + 1
    l, m = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")  # noqa: E741
    above = l > m
    a = np.sqrt(np.where(above, (4.0 * l * l - 1) / np.where(above, l * l - m * m, 1), 0))
    num = np.maximum((l - 1) ** 2 - m * m, 0)
    b = np.sqrt(np.where(above, num / np.maximum(4.0 * (l - 1) ** 2 - 1, 1), 0))
    ratios = np.sqrt((2.0 * np.arange(1, n) + 1) / (2.0 * np.arange(1, n)))
    n_mm = 0.5 / math.sqrt(math.pi) * np.concatenate([[1.0], np.cumprod(ratios)])
    flat_l = np.repeat(np.arange(n), 2 * np.arange(n) + 1)
    flat_m = np.concatenate([np.arange(-k, k + 1) for k in range(n)])
    row = flat_l * n + np.abs(flat_m)
    col = np.where(flat_m >= 0, flat_m, n - flat_m)  # Re for m >= 0, Im for m < 0
    scale = np.where(flat_m == 0, 1.0, math.sqrt(2))
    return a, b, n_mm, row, col, scale


def _basis(d, bands: int):
    """The real SH basis at unit ``d`` (any float dtype): the three-term recurrence in ``l``
    for every order ``m`` at once (one ``lax.scan`` over ``l``), so that tracing and
    compiling take ``O(L)`` operations, not ``O(L^2)``."""
    dtype = d.dtype
    a, b, n_mm, row, col, scale = (np.asarray(t) for t in _recurrence(bands))
    n = bands + 1
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    orders = jnp.arange(n)
    n_mm = jnp.asarray(n_mm, dtype)
    unroll = n <= 17  # small bands (the usual 2 to 16): a plain unrolled loop

    def power(carry, _):  # Re, Im of (x + i y)^m
        c, s = carry
        return (x * c - y * s, x * s + y * c), (c, s)

    _, (cs, sn) = jax.lax.scan(power, (jnp.ones_like(x), jnp.zeros_like(x)), None, n, unroll=unroll)

    def band(carry, xs):
        prev2, prev = carry
        a_l, b_l, l = xs  # noqa: E741
        cur = a_l * (z[..., None] * prev - b_l * prev2)
        cur = jnp.where(orders < l, cur, jnp.where(orders == l, n_mm, 0))
        return (prev, cur), cur

    zero = jnp.zeros((*x.shape, n), dtype)
    xs = (jnp.asarray(a, dtype), jnp.asarray(b, dtype), jnp.arange(n))
    _, leg = jax.lax.scan(band, (zero, zero), xs, unroll=unroll)  # [l, ..., m]
    leg = jnp.moveaxis(leg, 0, -2).reshape(*x.shape, n * n)
    trig = jnp.concatenate([jnp.moveaxis(cs, 0, -1), jnp.moveaxis(sn, 0, -1)], axis=-1)
    # (jnp.take with int32 indices: fancy indexing with NumPy int64 indices fails under x64
    # when the scan above was traced with int32 positions.)
    take = lambda t, i: jnp.take(t, jnp.asarray(i, jnp.int32), axis=-1)  # noqa: E731
    return take(leg, row) * take(trig, col) * jnp.asarray(scale, dtype)


def project(envmap, bands: int, *, level: int = 0) -> Float[Array, "K C"]:
    """SH coefficients ``[(L + 1)^2, C]`` of an environment map (any kind).

    ``c_i = sum_texels Omega_texel Y_i(d_texel) L_texel``, weighted by the exact texel solid
    angles (:meth:`~fresnelfit.envmap.AbstractEnvMap.solid_angles`); texels outside a map's
    domain have zero weight, so a :class:`~fresnelfit.envmap.Hemisphere` projects as radiance
    on ``y >= 0`` and 0 below.  Differentiable in the map's texels.
    """
    from .envmap import AbstractEnvMap

    if not isinstance(envmap, AbstractEnvMap):
        raise TypeError(f"envmap must be an environment map; got {type(envmap).__name__}")
    bands = _check_bands(bands)
    envmap._check_level(level)
    n_texels = int(np.prod(envmap.levels[level].shape[:3]))
    # The basis at every texel (float32, with about two live temporaries of it).
    check_memory(
        3 * 4 * n_texels * (bands + 1) ** 2,
        f"projecting a map of {n_texels} texels onto SH to band {bands}",
        hint="use fewer bands",
    )
    dirs = envmap.texel_directions(level)
    omega = envmap.solid_angles(level)
    y = basis(dirs, bands)  # [L, H, W, K]
    return jnp.einsum("lhwk,lhw,lhwc->kc", y, omega, envmap.levels[level])


def evaluate(
    coefficients: Float[ArrayLike, "K ..."], directions: Float[ArrayLike, "*batch 3"]
) -> Float[Array, "*batch_and_channels"]:
    """``sum_i c_i Y_i(d)`` at unit directions; ``coefficients`` is ``[(L + 1)^2, ...]``."""
    coeffs = jnp.asarray(coefficients)
    bands = _bands_of(coeffs.shape[0])
    y = basis(directions, bands)
    return jnp.tensordot(y, coeffs.astype(y.dtype), axes=(-1, 0))


def clamped_cosine_factors(bands: int) -> np.ndarray:
    r"""Funk-Hecke factors ``A_l`` of the clamped cosine ``max(0, cos theta)``, ``l = 0..L``.

    Ramamoorthi and Hanrahan 2001, eq. 8: ``A_0 = pi``, ``A_1 = 2 pi / 3``, ``A_l = 0`` for odd
    ``l > 1``, and for even ``l``
    ``A_l = 2 pi (-1)^(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2^l ((l/2)!)^2)``
    (so ``A_2 = pi / 4``).  Irradiance is the radiance convolved with this kernel:
    ``E_lm = A_l L_lm``.  Returns float64 NumPy.
    """
    bands = _check_bands(bands)
    check_memory(24 * (bands + 1), f"the clamped-cosine factors to band {bands}")
    out = np.zeros(bands + 1)
    out[0] = math.pi
    if bands >= 1:
        out[1] = 2 * math.pi / 3
    if bands >= 2:
        # l! / (2^l ((l/2)!)^2) = C(2h, h) / 4^h for l = 2h, by its ratio (2h - 1) / (2h)
        # (no factorials: exact to rounding and fast at any band).
        h = np.arange(1, bands // 2 + 1)
        central = np.cumprod((2.0 * h - 1) / (2.0 * h))
        ls = 2 * h
        out[ls] = 2 * math.pi * np.where(h % 2, 1.0, -1.0) / ((ls + 2) * (ls - 1)) * central
    return out


def convolve(coefficients: Float[ArrayLike, "K ..."], factors) -> Float[Array, "K ..."]:
    """Zonal convolution: multiply band ``l`` of ``coefficients`` by ``factors[l]``.

    ``factors`` are the Funk-Hecke factors ``A_l`` of a rotationally symmetric kernel ``k``:
    ``A_l = 2 pi int_{-1}^{1} k(t) P_l(t) dt`` (:func:`clamped_cosine_factors` for the clamped
    cosine; for a normalized Phong lobe of exponent ``s`` they follow from its Legendre
    expansion).  ``factors`` may have more bands than needed; it must not have fewer.
    """
    coeffs = jnp.asarray(coefficients)
    bands = _bands_of(coeffs.shape[0])
    f = jnp.asarray(factors, dtype=coeffs.dtype)
    if f.ndim != 1 or f.shape[0] < bands + 1:
        raise ValueError(
            f"factors must be a vector of at least {bands + 1} band factors; got shape "
            f"{tuple(f.shape)}"
        )
    per_coeff = jnp.repeat(
        f[: bands + 1],
        np.array([2 * l + 1 for l in range(bands + 1)]),  # noqa: E741
        total_repeat_length=(bands + 1) ** 2,
    )
    return coeffs * per_coeff.reshape((-1,) + (1,) * (coeffs.ndim - 1))


def irradiance_coefficients(coefficients: Float[ArrayLike, "K ..."]) -> Float[Array, "K ..."]:
    """SH coefficients of irradiance ``E(n) = int L(w) max(0, n . w) dw`` from those of
    radiance: the band-``L`` generalisation of Ramamoorthi and Hanrahan (``E_lm = A_l L_lm``).
    A diffuse surface of albedo ``kd`` reflects ``kd E / pi``."""
    coeffs = jnp.asarray(coefficients)
    return convolve(coeffs, clamped_cosine_factors(_bands_of(coeffs.shape[0])))


def irradiance_matrix(coefficients: Float[ArrayLike, "K ..."]) -> Float[Array, "4 4 ..."]:
    r"""Ramamoorthi and Hanrahan's 4x4 matrix ``M`` (per channel): ``E(n) = n^T M n``.

    R. Ramamoorthi and P. Hanrahan, "An Efficient Representation for Irradiance Environment
    Maps", SIGGRAPH 2001, eq. 12, with ``n = (x, y, z, 1)`` and the constants
    :data:`RH_CONSTANTS` ``c1..c5``:

    ``M = [[c1 L22, c1 L2-2, c1 L21, c2 L11], [c1 L2-2, -c1 L22, c1 L2-1, c2 L1-1],
    [c1 L21, c1 L2-1, c3 L20, c2 L10], [c2 L11, c2 L1-1, c2 L10, c4 L00 - c5 L20]]``.

    Uses the first 9 coefficients (bands 0-2) of the radiance ``coefficients``.
    """
    coeffs = jnp.asarray(coefficients)
    if _bands_of(coeffs.shape[0]) < 2:
        raise ValueError("irradiance_matrix needs at least bands 0-2 (9 coefficients)")
    c1, c2, c3, c4, c5 = RH_CONSTANTS
    L = [coeffs[i] for i in range(9)]
    l00, l1m1, l10, l11, l2m2, l2m1, l20, l21, l22 = L
    rows = [
        [c1 * l22, c1 * l2m2, c1 * l21, c2 * l11],
        [c1 * l2m2, -c1 * l22, c1 * l2m1, c2 * l1m1],
        [c1 * l21, c1 * l2m1, c3 * l20, c2 * l10],
        [c2 * l11, c2 * l1m1, c2 * l10, c4 * l00 - c5 * l20],
    ]
    return jnp.stack([jnp.stack(r) for r in rows])


def irradiance_quadratic(
    matrix: Float[ArrayLike, "4 4 ..."], normals: Float[ArrayLike, "*batch 3"]
) -> Float[Array, "*batch_and_channels"]:
    """``n^T M n`` with ``n = (x, y, z, 1)`` for unit ``normals`` (:func:`irradiance_matrix`).

    ``normals`` are normalized first and zero or non-finite concrete ones raise ``ValueError``,
    as in :func:`basis` (under ``jit`` a zero normal gives ``M[3, 3]``, NaN gives NaN).
    """
    check_directions(normals, "normals")
    m = jnp.asarray(matrix)
    n = jnp.asarray(normals, dtype=m.dtype)
    n2 = jnp.sum(n * n, axis=-1, keepdims=True)
    n = jnp.where(n2 > 0, n * jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1)), 0)
    h = jnp.concatenate([n, jnp.ones_like(n[..., :1])], axis=-1)
    return (
        jnp.einsum("...i,ij...,...j->...", h, m, h)
        if m.ndim == 2
        else jnp.einsum("...i,ijc,...j->...c", h, m, h)
    )
