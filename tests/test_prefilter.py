"""fresnelfit.prefilter: white furnace, closed-form lobe convolutions, gradients in s."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import envmap as E
from fresnelfit import prefilter as P
from fresnelfit import sh


def unit(n, seed):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def linear_field():
    # L(v) = 1 + 0.5 v_x: its Phong prefiltering is known in closed form (see below).
    return E.from_function(
        "cube", lambda v: jnp.stack([1 + 0.5 * v[..., 0]], -1), 48, supersample=2
    )


@pytest.mark.parametrize("kind", ["latlong", "cube", "dual_paraboloid", "sphere"])
def test_white_furnace(kind):
    m = E.from_function(kind, lambda d: jnp.full((*d.shape[:-1], 2), 3.0), 32)
    d = unit(20, 0)
    for s in (1.0, 64.0, 1e4):
        # The discrete weights are normalized to sum to one: exactly constant (to rounding).
        np.testing.assert_allclose(P.phong_at(m, d, s), 3.0, rtol=1e-5)
    np.testing.assert_allclose(P.phong(m, 8.0).levels[0], 3.0, rtol=1e-5)  # float32 sums
    # Irradiance of a constant L is pi L.  Both methods carry the texel quadrature error at
    # 32^2 texels: the SH projection of a constant leaks ~h^2 into bands 1-2 (sum of Omega Y_lm
    # at texel centres is not exactly 0), the texel sum meets the clamped cosine's kink.
    # Measured up to 1e-3 and 2.5e-3 (sphere map, whose texels stretch towards -Z).
    np.testing.assert_allclose(P.irradiance_at(m, d, method="sh"), 3 * np.pi, rtol=3e-3)
    np.testing.assert_allclose(P.irradiance_at(m, d, method="brute"), 3 * np.pi, rtol=4e-3)


def test_phong_of_linear_field_matches_funk_hecke(linear_field):
    # Convolving a band-1 field a + b (v . x) with the normalized lobe (s + 1)/(2 pi) max(0,t)^s
    # scales band 1 by int_0^1 (s + 1) t^(s + 1) dt = (s + 1)/(s + 2).
    d = unit(200, 1)
    for s in (1.0, 8.0, 64.0):
        want = 1 + 0.5 * (s + 1) / (s + 2) * d[:, 0]
        got = np.asarray(P.phong_at(linear_field, d, s))[:, 0]
        # 48^2 texels per face (1.9 degrees); discrete normalization: ~1e-3 for s <= 64.
        np.testing.assert_allclose(got, want, atol=2e-3, err_msg=str(s))


def test_phong_preserves_the_mean(linear_field):
    out = P.phong(linear_field, 8.0)
    np.testing.assert_allclose(out.mean_radiance(), linear_field.mean_radiance(), rtol=1e-3)


def test_phong_gradient_in_exponent(linear_field):
    d = unit(8, 2)

    def f(s):
        return P.phong_at(linear_field, d, s).sum()

    for s in (4.0, 20.0, 200.0):
        g = float(jax.grad(f)(s))
        # Analytic: d/ds of sum 1 + 0.5 (s+1)/(s+2) x = 0.5 sum(x) / (s+2)^2, up to the
        # discretization above; central differences (float32 maps, h = s/20) agree to ~2%.
        h = s / 20
        fd = (float(f(s + h)) - float(f(s - h))) / (2 * h)
        analytic = 0.5 * d[:, 0].sum() / (s + 2) ** 2
        assert g == pytest.approx(fd, rel=0.05, abs=2e-6)
        assert g == pytest.approx(analytic, rel=0.1, abs=5e-6)
        assert np.isfinite(g)
    assert np.isfinite(float(jax.grad(f)(1e4)))


@pytest.mark.parametrize("kind", ["latlong", "cube", "dual_paraboloid", "sphere"])
def test_sh_irradiance_matches_brute_force_for_band_limited_light(kind):
    coeffs = np.zeros((9, 1))
    coeffs[0], coeffs[1], coeffs[6], coeffs[7] = 2.0, 0.6, 0.4, -0.3
    m = E.from_function(kind, lambda d: sh.evaluate(coeffs, d), 48, supersample=2)
    n = unit(64, 3)
    brute = np.asarray(P.irradiance_at(m, n, method="brute"))
    # A band-2 field's irradiance is exactly its bands 0-2 convolved: the two differ only by
    # the texel quadrature of each (48^2 texels; worst on the sphere map's stretched rim).
    np.testing.assert_allclose(P.irradiance_at(m, n, method="sh"), brute, rtol=6e-3)
    irr = P.irradiance(m, method="sh")
    assert type(irr) is type(m) and irr.resolution == m.resolution


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: P.phong_at(np.zeros(3), np.ones((1, 3)), 4.0), TypeError, "environment map"),
        (
            lambda: P.phong_at(E.LatLong(np.ones((4, 8, 1))), np.ones((1, 3)), 0.0),
            ValueError,
            "exponent",
        ),
        (
            lambda: P.phong_at(E.LatLong(np.ones((4, 8, 1))), np.ones((1, 2)), 4.0),
            ValueError,
            r"\[\.\.\., 3\]",
        ),
        (
            lambda: P.irradiance_at(E.LatLong(np.ones((4, 8, 1))), np.ones((1, 3)), method="mc"),
            ValueError,
            "method",
        ),
    ],
)
def test_invalid_input(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_gloss_exponents_follow_cmft():
    # n = 2^(glossScale * g + glossBias), g = 1 - level / (levels - 1); levels <= log2(size) + 1.
    e = P.gloss_exponents(8, gloss_scale=10, gloss_bias=1, size=128)
    assert len(e) == 8
    for level, n in enumerate(e):
        assert n == pytest.approx(2 ** (10 * (1 - level / 7) + 1))
    assert len(P.gloss_exponents(12, size=128)) == 8
    with pytest.raises(ValueError, match="levels"):
        P.gloss_exponents(0)


@pytest.fixture(scope="module")
def small_chain():
    m = E.from_function(
        "cube", lambda v: jnp.stack([1 + 0.5 * v[..., 0] + 0.3 * v[..., 1] * v[..., 2]], -1), 16
    )
    return P.chain(m, levels=4, gloss_scale=6, gloss_bias=1)


def test_chain_levels_and_interpolation(small_chain):
    c = small_chain
    assert c.exponents == (128.0, 32.0, 8.0, 2.0)
    assert [m.resolution for m in c.maps] == [(16, 16), (8, 8), (4, 4), (2, 2)]
    d = unit(30, 4)
    for level, e in enumerate(c.exponents):  # exactly the level at its own exponent
        np.testing.assert_allclose(c.sample(d, e), c.maps[level].sample(d), atol=1e-6)
    # Halfway in log2 between levels 1 and 2: the mean of the two.
    mid = c.sample(d, 16.0)
    np.testing.assert_allclose(mid, 0.5 * (c.maps[1].sample(d) + c.maps[2].sample(d)), atol=1e-6)
    np.testing.assert_allclose(c.sample(d, 1e6), c.maps[0].sample(d), atol=1e-6)  # clamps


def test_chain_is_differentiable_in_the_exponent(small_chain):
    d = unit(10, 5)
    c = small_chain

    def f(s):
        return c.sample(d, s).sum()

    log_e = np.log2(c.exponents)
    for s in (3.0, 20.0, 100.0):
        g = float(jax.grad(f)(s))
        # Closed form in float64: between levels l and l + 1 the sample is linear in the level
        # coordinate lam = l + (log2 e_l - log2 s) / (log2 e_l - log2 e_(l+1)).
        lo = int(np.searchsorted(-log_e, -np.log2(s))) - 1
        dlam_ds = -1 / (s * np.log(2) * (log_e[lo] - log_e[lo + 1]))
        hi_sum = np.asarray(c.maps[lo + 1].sample(d), np.float64).sum()
        lo_sum = np.asarray(c.maps[lo].sample(d), np.float64).sum()
        assert g == pytest.approx((hi_sum - lo_sum) * dlam_ds, rel=1e-4)
    with pytest.raises(ValueError, match="decreasing"):
        P.PrefilteredChain(small_chain.maps[:2], (1.0, 2.0))
