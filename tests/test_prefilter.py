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


def definition_and_derivative(m, q, s):
    """The definition ``P_s(q)`` and its exact derivative in ``s`` in float64 NumPy:
    ``dP/ds = sum_i w_i log(c_i) (L_i - P) / sum_i w_i`` with ``w_i = Omega_i max(0, c_i)^s``."""
    d = np.asarray(m.texel_directions(), np.float64).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    omega = np.asarray(m._solid_angles(*m.resolution), np.float64).reshape(-1)
    radiance = np.asarray(m.levels[0], np.float64).reshape(-1, m.channels)
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    c = q @ d.T
    logc = np.where(c > 0, np.log(np.where(c > 0, c, 1.0)), 0.0)
    with np.errstate(divide="ignore"):  # texels outside a disk kind's domain: Omega = 0
        logw = np.where((c > 0) & (omega > 0), s * logc + np.log(omega), -np.inf)
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    value = (w @ radiance) / w.sum(axis=1, keepdims=True)
    dev = radiance[None, :, :] - value[:, None, :]
    deriv = np.einsum("nt,ntc->nc", w * logc, dev) / w.sum(axis=1, keepdims=True)
    return value, deriv


def test_phong_gradient_in_exponent(linear_field):
    d = unit(8, 2)

    def f(s):
        return P.phong_at(linear_field, d, s).sum()

    for s in (2.0, 4.0, 20.0, 200.0, 3000.0, 1e4):
        g = float(jax.grad(f)(s))
        value, deriv = definition_and_derivative(linear_field, d, s)
        want = deriv.sum()
        # float32 against the exact derivative of the same discrete sum: the derivative of a
        # normalized sum is a difference of two sums (sum w log(c) L / sum w and P times
        # sum w log(c) / sum w) that cancel to 2-3 digits; measured 2.5e-6 relative (s = 2)
        # to 5e-4 (s = 3000).  Floor: changing s by 1 changes the value by about s g, which
        # float32 resolves to 1e-6 of the value.
        assert abs(g - want) <= 2e-3 * abs(want) + 1e-6 * value.sum() / s, (s, g, want)
        if s <= 200:
            # The closed form of the continuous lobe (module above: band 1 scaled by
            # (s + 1) / (s + 2)): d/ds = 0.5 sum(x) / (s + 2)^2; the discrete sum differs by
            # its quadrature error, measured up to 7.3e-4 relative (s = 20) at 48^2 texels.
            analytic = 0.5 * d[:, 0].astype(np.float64).sum() / (s + 2) ** 2
            assert g == pytest.approx(analytic, rel=3e-3), s
    # A traced exponent outside (0, 1e4] is clamped (derivative 0 beyond the end, and the
    # full derivative at the end itself, not half of it).
    assert float(jax.grad(f)(2e4)) == 0.0
    value, deriv = definition_and_derivative(linear_field, d, 1e4)
    assert float(jax.grad(f)(1e4)) == pytest.approx(deriv.sum(), rel=2e-3)


@pytest.mark.parametrize("kind", ["cube", "dual_paraboloid"])
def test_phong_table_is_the_definition_at_every_exponent(kind):
    """PhongTable (what fitting evaluates) against the float64 definition and its exact
    derivative in s, on an HDR map with detail at the texel scale (a disk kind too: texels
    outside the disks drop out)."""
    m = E.from_function(
        kind,
        lambda v: jnp.exp(
            2 * jnp.stack([v[..., 0], jnp.sin(9 * v[..., 1] * v[..., 2]), -v[..., 2]], -1)
        ),
        16,
    )
    d = unit(40, 3).reshape(8, 5, 3)
    table = P.phong_table(m, d)
    assert table.shape == (8, 5)
    for s in (0.5, 3.0, 40.0, 700.0, 1e4):
        value, deriv = definition_and_derivative(m, d.reshape(-1, 3), s)
        got = np.asarray(table(s)).reshape(-1, 3)
        # float32 sums of up to 1536 positive terms: measured 6e-7 of the value.
        np.testing.assert_allclose(got, value, rtol=5e-6)
        np.testing.assert_allclose(got, np.asarray(P.phong_at(m, d, s)).reshape(-1, 3), rtol=5e-6)
        # The custom JVP against the exact derivative (as test_phong_gradient_in_exponent:
        # a difference of two sums that cancel to 2-3 digits, with the same float32 floor).
        jac = np.asarray(jax.jacfwd(lambda e: table(e))(jnp.float32(s))).reshape(-1, 3)
        scale = 2e-3 * np.abs(deriv) + 1e-6 * np.abs(value) / s
        assert np.all(np.abs(jac - deriv) <= scale), (s, np.max(np.abs(jac - deriv) / scale))
        grad = float(jax.grad(lambda e: table(e).sum())(jnp.float32(s)))
        assert grad == pytest.approx(float(jac.sum()), rel=1e-5)
    with pytest.raises(ValueError, match="exponent must be finite and > 0"):
        table(0.0)


def test_environment_with_lookups_keeps_its_directions():
    from fresnelfit import lighting

    m = E.from_function("cube", lambda v: jnp.stack([1 + 0.5 * v[..., 0]] * 3, -1), 8)
    env = lighting.Environment(m)
    d = unit(6, 1)
    tab = env.with_lookups(d)
    np.testing.assert_allclose(tab.specular(d, 12.0), env.specular(d, 12.0), rtol=5e-6)
    with pytest.raises(ValueError, match=r"the \[6\] directions this environment was tabulated"):
        tab.specular(d[:4], 12.0)
    # a chain is cheap to look up already: its strategy tabulates nothing
    chain = lighting.Environment(m, specular=lighting.ChainPhong(4))
    assert chain.with_lookups(d) is chain
    with pytest.raises(TypeError, match="tables must be True or False"):
        lighting.ExactPhong(tables="no")
    # prepare_lookups (what a fit calls before it has the directions) checks the range
    for e in (env, chain):
        e.prepare_lookups(exponents=(8.0, 16.0))
        for bad in ((5.0,), (16.0, 8.0), (0.0, 1.0), "ab"):
            with pytest.raises(ValueError, match=r"exponents must be \(lo, hi\)"):
                e.prepare_lookups(exponents=bad)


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
    samples = [np.asarray(m.sample(d), np.float64).sum() for m in c.maps]

    def reference(s):
        """The chain's definition in float64: linear in the level coordinate
        lam = l + (log2 e_l - log2 s) / (log2 e_l - log2 e_(l+1)) between levels l, l + 1,
        of the levels' own (float32) samples."""
        s = min(max(s, c.exponents[-1]), c.exponents[0])
        lo = min(int(np.searchsorted(-log_e, -np.log2(s), side="right")) - 1, len(log_e) - 2)
        lam = (log_e[lo] - np.log2(s)) / (log_e[lo] - log_e[lo + 1])
        return (1 - lam) * samples[lo] + lam * samples[lo + 1]

    for s in (2.5, 3.0, 20.0, 33.0, 100.0, 127.0):
        g = float(jax.grad(f)(s))
        # float64 central differences of the float64 reference (exactly linear in log2 s
        # between levels, so only rounding remains: ~1e-12); the JAX side sums float32
        # samples with float32 weights: measured within 2e-6 relative.
        h = s * 1e-6
        fd = (reference(s + h) - reference(s - h)) / (2 * h)
        assert g == pytest.approx(fd, rel=2e-5), s
        assert float(f(s)) == pytest.approx(reference(s), rel=2e-6), s
    # Outside the ladder the sample is constant: derivative 0 (also for s <= 0 under jit).
    for s in (1.0, 500.0, 0.0, -3.0):
        assert float(jax.jit(jax.grad(f))(s)) == 0.0, s
    with pytest.raises(ValueError, match="decreasing"):
        P.PrefilteredChain(small_chain.maps[:2], (1.0, 2.0))
