"""fresnelfit.sh against closed forms, mpmath, quadrature and brute-force irradiance."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest

from fresnelfit import envmap as E
from fresnelfit import io, sh


def unit(n, seed):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def real_sh_mpmath(l, m, d):  # noqa: E741
    """Real SH from mpmath's complex ones (which carry the Condon-Shortley phase)."""
    theta = math.acos(max(-1.0, min(1.0, d[2])))
    phi = math.atan2(d[1], d[0])
    c = complex(mpmath.spherharm(l, abs(m), theta, phi))
    if m == 0:
        return c.real
    return math.sqrt(2) * (-1) ** m * (c.real if m > 0 else c.imag)


def test_low_bands_match_ramamoorthi_hanrahan_table():
    d = unit(50, 0)
    x, y, z = d.T
    want = np.stack(
        [
            0.282095 + 0 * x,
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        -1,
    )
    # The table's constants are rounded to 6 digits: 1e-6 relative.
    np.testing.assert_allclose(sh.basis(d, 2), want, atol=2e-6)


@pytest.mark.parametrize(
    "dtype", [np.float32, pytest.param(np.float64, marks=pytest.mark.x64, id="float64")]
)
def test_high_bands_match_mpmath(dtype):
    bands = 16
    d = np.concatenate([unit(6, 1), [[0, 0, 1], [0, 0, -1], [1, 0, 0]]])
    got = np.asarray(sh.basis(d.astype(dtype), bands))
    assert got.dtype == dtype
    # float32: values are O(1) (|Y| <= sqrt((2L+1)/(4 pi)) = 1.6) built by ~2L recurrence steps
    # of a well-conditioned recurrence: ~1e-6; float64 ~1e-13.
    tol = 5e-6 if dtype == np.float32 else 1e-12
    for k, dk in enumerate(d):
        for l in range(bands + 1):  # noqa: E741
            for m in range(-l, l + 1):
                want = real_sh_mpmath(l, m, dk)
                assert abs(got[k, sh.index(l, m)] - want) < tol, (l, m, dk)


@pytest.mark.x64  # float64 directions, so the Gram matrix is the identity to 1e-12
def test_orthonormal_under_exact_quadrature():
    # Gauss-Legendre in cos(theta) x uniform in phi is exact for polynomials of degree < 2n in
    # z and < n_phi in phi: the Gram matrix of bands <= 8 must be the identity to rounding.
    bands, n = 8, 24
    t, w = np.polynomial.legendre.leggauss(n)
    phi = 2 * np.pi * np.arange(2 * n) / (2 * n)
    tt, pp = np.meshgrid(t, phi, indexing="ij")
    st = np.sqrt(1 - tt * tt)
    d = np.stack([st * np.cos(pp), st * np.sin(pp), tt], -1).reshape(-1, 3)
    weights = np.repeat(w, 2 * n) * (2 * np.pi / (2 * n))
    y = np.asarray(sh.basis(d, bands))
    gram = np.einsum("nk,n,nj->kj", y, weights, y)
    np.testing.assert_allclose(gram, np.eye(sh.num_coefficients(bands)), atol=1e-12)


def test_basis_gradient_is_finite_at_the_poles():
    for d in ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]):
        g = jax.jacfwd(lambda v: sh.basis(v, 6))(jnp.asarray(d, jnp.float32))
        assert np.all(np.isfinite(g))


def test_project_evaluate_round_trip():
    bands = 4
    coeffs = np.random.default_rng(2).normal(size=(sh.num_coefficients(bands), 2)) * 0.3
    field = lambda d: sh.evaluate(coeffs, d)  # noqa: E731
    for kind, res in (("cube", 64), ("latlong", 96), ("dual_paraboloid", 96)):
        m = E.from_function(kind, field, res, supersample=2)
        got = np.asarray(sh.project(m, bands))
        # Texel averages of a band-4 field, weighted by exact solid angles: the quadrature error
        # is O(h^2) with h the texel size (~1-2 degrees): ~1e-3.
        np.testing.assert_allclose(got, coeffs, atol=3e-3, err_msg=kind)
    np.testing.assert_allclose(
        sh.evaluate(coeffs, unit(5, 3)), np.asarray(sh.basis(unit(5, 3), bands)) @ coeffs, atol=1e-6
    )


def test_clamped_cosine_factors_match_funk_hecke_integral():
    factors = sh.clamped_cosine_factors(10)
    assert factors[:3] == pytest.approx([math.pi, 2 * math.pi / 3, math.pi / 4], abs=1e-15)
    for band in range(11):
        want = float(
            2 * mpmath.pi * mpmath.quad(lambda t, b=band: t * mpmath.legendre(b, t), [0, 1])
        )
        assert factors[band] == pytest.approx(want, abs=1e-12), band


def test_directional_light_band_limited_irradiance():
    # A delta light of unit power from l0 has coefficients Y_i(l0).  Its 9-term irradiance is
    # the clamped cosine truncated to bands 0-2: E(theta) = 1/4 + cos/2 + (5/32)(3 cos^2 - 1),
    # which at 90 degrees from the light is 3/32 = 0.09375 instead of 0 (about 9.4% of the peak).
    l0 = np.array([0.3, 0.5, 0.8])
    l0 /= np.linalg.norm(l0)
    coeffs = np.asarray(sh.basis(l0, 2))[:, None]
    irr = sh.irradiance_coefficients(coeffs)
    theta = np.linspace(0, np.pi, 37)
    # Normals at angle theta from l0 in the plane of l0 and an orthogonal axis.
    ortho = np.cross(l0, [1.0, 0, 0])
    ortho /= np.linalg.norm(ortho)
    normals = np.cos(theta)[:, None] * l0 + np.sin(theta)[:, None] * ortho
    c = np.cos(theta)
    want = 0.25 + 0.5 * c + 5 / 32 * (3 * c * c - 1)
    np.testing.assert_allclose(sh.evaluate(irr, normals)[:, 0], want, atol=1e-6)
    assert float(sh.evaluate(irr, normals[18:19])[0, 0]) == pytest.approx(3 / 32, abs=1e-6)
    # The quadratic form of Ramamoorthi and Hanrahan gives the same (their c1..c5 are rounded
    # to 6 digits).
    quad = sh.irradiance_quadratic(sh.irradiance_matrix(coeffs), normals)[:, 0]
    np.testing.assert_allclose(quad, want, atol=2e-6)


def brute_force_irradiance(m, normals):
    """E(n) = sum over texels of Omega L max(0, n . d): the definition, as a plain sum."""
    d = np.asarray(m.texel_directions()).reshape(-1, 3)
    omega = np.asarray(m.solid_angles()).reshape(-1)
    radiance = np.asarray(m.levels[0]).reshape(-1, m.channels)
    cosines = np.maximum(0.0, np.asarray(normals) @ d.T)
    return (cosines * omega) @ radiance


def test_irradiance_of_band_limited_field_matches_brute_force():
    coeffs = np.zeros((9, 1))
    coeffs[0], coeffs[2], coeffs[4], coeffs[8] = 2.0, 0.7, -0.4, 0.3
    m = E.from_function("cube", lambda d: sh.evaluate(coeffs, d), 48, supersample=2)
    normals = unit(64, 4)
    brute = brute_force_irradiance(m, normals)
    # A band-2 field's irradiance is exactly bands 0-2 of the convolution.
    sh_irr = np.asarray(sh.evaluate(sh.irradiance_coefficients(sh.project(m, 2)), normals))
    np.testing.assert_allclose(sh_irr, brute, rtol=2e-3)  # texel-sum quadrature at 48^2/face


@pytest.mark.slow
@pytest.mark.parametrize("name", ["courtyard", "city", "studio", "sunset", "StageEnvLatLong"])
def test_real_hdri_sh_irradiance_against_brute_force(name):
    """Ramamoorthi and Hanrahan report ~1% average error for their (sun-free) probes.  These
    probes have a sun or small studio lights, whose irradiance has more energy above band 2:
    measured mean relative errors of the 9-term fit are 1.5% (sunset) to 11% (studio), and they
    fall steadily with more bands (the band-L generalisation), which is what shows that the
    remaining error is truncation, not a mistake."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", io.EnvmapIOWarning)
        probe = io.read_envmap(Path(__file__).parent / "data" / "envmaps" / f"{name}.exr")
    small = E.resample(probe, "latlong", (128, 256), supersample=4)
    normals = unit(400, 5)
    lum = lambda x: np.asarray(x) @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    brute = lum(brute_force_irradiance(small, normals))
    errors = {}
    for bands in (2, 4, 8):
        approx = lum(sh.evaluate(sh.irradiance_coefficients(sh.project(small, bands)), normals))
        errors[bands] = np.abs(approx - brute) / brute
    print(name, {b: f"mean {e.mean():.2%} max {e.max():.2%}" for b, e in errors.items()})
    assert errors[2].mean() < 0.12
    assert errors[4].mean() < 0.7 * errors[2].mean()
    assert errors[8].mean() < 0.4 * errors[2].mean()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: sh.basis(np.ones((2, 2)), 2), r"\[\.\.\., 3\]"),
        (lambda: sh.basis(np.ones((2, 3)), -1), "bands"),
        (lambda: sh.evaluate(np.ones((5, 1)), np.ones((2, 3))), r"\(L \+ 1\)\^2"),
        (lambda: sh.convolve(np.ones((9, 1)), [1.0, 2.0]), "at least 3"),
        (lambda: sh.irradiance_matrix(np.ones((4, 1))), "9 coefficients"),
        (lambda: sh.index(2, 3), "l >= 0"),
    ],
)
def test_invalid_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_project_needs_a_map():
    with pytest.raises(TypeError, match="environment map"):
        sh.project(np.zeros((4, 8, 3)), 2)
