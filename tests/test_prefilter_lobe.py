"""Phong prefiltering has the right lobe: analytic convolution of spherical harmonics.

The white-furnace tests cannot see the lobe's shape (a constant map stays constant whatever
the weights, since the sum is divided by its own weights).  A zonal kernel ``k(c)`` instead
multiplies each spherical-harmonic band ``l`` by the Funk-Hecke factor

    ``lambda_l = int_{-1}^{1} k(c) P_l(c) dc / int_{-1}^{1} k(c) dc``,

so for a band-``l`` field ``Y`` the prefiltered map is ``lambda_l Y``.  For the clamped Phong
lobe ``max(0, c)^s``: ``lambda_l = (s + 1) int_0^1 c^s P_l(c) dc``, e.g.
``lambda_1 = (s + 1) / (s + 2)`` and ``lambda_2 = (3 (s + 1) / (s + 3) - 1) / 2`` (checked
against mpmath below).  An exponent off by one, an unclamped cosine or Blinn's half-angle lobe
``cos(theta / 2)^s`` change these factors by far more than the tolerance (verified by hand).

The fields are band-limited polynomials (harmonic and homogeneous of degree ``l``), written
out here (not taken from ``fresnelfit.sh``), sampled at the texel centres of a 6 x 64^2 cube.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

from fresnelfit import envmap as E
from fresnelfit import prefilter as P

N = 64
FIELDS = {  # band l: a pure degree-l spherical harmonic (a few for l = 1, 2)
    1: lambda d: 0.6 * d[..., 0] - 0.3 * d[..., 1] + 0.2 * d[..., 2],
    2: lambda d: 3 * d[..., 2] ** 2 - 1 + 2 * d[..., 0] * d[..., 1],
    3: lambda d: 15 * d[..., 0] * d[..., 1] * d[..., 2],
    4: lambda d: 35 * d[..., 2] ** 4 - 30 * d[..., 2] ** 2 + 3,
}
AMPLITUDE = {1: 0.7, 2: 2.0, 3: 15 / 3**1.5, 4: 8.0}  # max |field| on the sphere
OFFSET = 1.0  # a constant passes through exactly (signed maps are fine: linear filtering)


def factor(band: int, s: float) -> float:
    """``lambda_l`` of the clamped lobe by quadrature (mpmath, 30 digits)."""
    with mpmath.workdps(30):
        num = mpmath.quad(lambda c: c**s * mpmath.legendre(band, c), [0, 1])
        return float((s + 1) * num)


def tolerance(band: int) -> float:
    # The discrete normalized sum is a midpoint quadrature over texels with exact solid
    # angles: error O(h^2), h = pi / (2 N) the texel size.  Measured for bands 1-4 and
    # s <= 64 at N = 32 and 64: at most 0.10 h^2 max|field| (it scales as h^2: 4x from 32 to
    # 64); 0.15 h^2 leaves 50% margin.  An exponent off by one moves lambda_l by at least
    # 2.3e-4 here (band 1, s = 64), 2.5 times this tolerance.
    return 0.15 * (math.pi / (2 * N)) ** 2 * AMPLITUDE[band]


@pytest.fixture(scope="module", params=sorted(FIELDS))
def band_map(request):
    band = request.param
    f = FIELDS[band]
    m = E.from_function("cube", lambda d: jnp.stack([OFFSET + f(d)], -1), N)
    return band, f, m


def test_factors_closed_forms():
    for s in (1.0, 2.5, 16.0, 64.0, 1000.0):
        assert factor(1, s) == pytest.approx((s + 1) / (s + 2), rel=1e-12)
        assert factor(2, s) == pytest.approx((3 * (s + 1) / (s + 3) - 1) / 2, rel=1e-12)
    assert factor(3, 1.0) == pytest.approx(0.0, abs=1e-15)  # int_0^1 c P_3 = 0


@pytest.mark.parametrize("s", [1.0, 4.0, 7.5, 16.0, 64.0])
def test_fast_phong_multiplies_each_band_by_its_factor(band_map, s):
    band, f, m = band_map
    out = P.phong(m, s, method="fast")
    d = np.asarray(out.texel_directions(), np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = np.asarray(out.levels[0], np.float64).reshape(-1) - OFFSET
    want = factor(band, s) * f(d)
    err = np.abs(got - want).max()
    assert err <= tolerance(band), f"band {band}, s={s}: error {err:.3g}"
    # ... and the neighbouring exponents' factors are excluded (what the test can resolve).
    off = abs(factor(band, s + 1) - factor(band, s)) * AMPLITUDE[band]
    assert off > 2 * tolerance(band)


@pytest.mark.parametrize("s", [1.0, 16.0, 64.0])
def test_brute_phong_at_multiplies_each_band_by_its_factor(band_map, s):
    band, f, m = band_map
    d = np.random.default_rng(band).normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = np.asarray(P.phong_at(m, d.astype(np.float32), s), np.float64)[:, 0] - OFFSET
    # Off the texel centres the discrete sum has the same O(h^2) quadrature error.
    err = np.abs(got - factor(band, s) * f(d)).max()
    assert err <= tolerance(band), f"band {band}, s={s}: error {err:.3g}"


def test_chain_levels_multiply_each_band_by_their_factor():
    # Each level of a chain is a phong map at a coarser resolution; its texel values carry
    # the coarser level's own quadrature error (h doubles per level) only through the source
    # (always 64^2), so the same tolerance holds at every level's texel centres.
    f = FIELDS[2]
    m = E.from_function("cube", lambda d: jnp.stack([OFFSET + f(d)], -1), N)
    c = P.chain(m, levels=4, gloss_scale=6, gloss_bias=0)  # s = 64, 16, 4, 1
    for level, (s, lm) in enumerate(zip(c.exponents, c.maps, strict=True)):
        d = np.asarray(lm.texel_directions(), np.float64).reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        got = np.asarray(lm.levels[0], np.float64).reshape(-1) - OFFSET
        err = np.abs(got - factor(2, s) * f(d)).max()
        assert err <= tolerance(2), f"level {level}, s={s}: error {err:.3g}"
