"""GLSL shading (fresnelfit.gl.shading) against the JAX shaders and against float64 references
written here from the definitions (SciPy's complex spherical harmonics, SciPy quadrature, the
amplitude Fresnel equations of tests/fresnel_reference.py).

Every model is evaluated per pixel at random normals and views (``gl.shading.shade``), with no
rasterization in between, so each pixel is one float32 formula on both sides.
"""

from __future__ import annotations

import math

import fresnel_reference as ref
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, special

from fresnelfit import envmap, fresnel, lighting, shading
from fresnelfit.gl import shading as gls

N_PIXELS = 2000


@pytest.fixture(scope="module")
def cube():
    rng = np.random.default_rng(11)
    # Smooth enough that a band-4 SH expansion is meaningful, with a bright lobe (an HDR sky).
    d = np.asarray(envmap.CubeMap(np.zeros((6, 16, 16, 1), np.float32)).texel_directions())
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sun = np.exp(20 * (d @ np.array([0.3, 0.8, 0.52]) - 1))[..., None] * [30.0, 25.0, 20.0]
    noise = rng.uniform(0.2, 1.0, (6, 16, 16, 3))
    return envmap.CubeMap((sun + noise).astype(np.float32))


@pytest.fixture(scope="module")
def pixels():
    rng = np.random.default_rng(12)
    n = rng.normal(size=(N_PIXELS, 3))
    v = rng.normal(size=(N_PIXELS, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    v = np.where(np.sum(n * v, -1, keepdims=True) < 0, -v, v)  # front-facing
    return n, v


MODELS = {
    "dielectric": lambda: fresnel.Dielectric(jnp.array([1.4, 1.5, 1.6])),
    "schlick": lambda: fresnel.Schlick(jnp.array([0.02, 0.04, 0.08])),
    "conductor": lambda: fresnel.Conductor(jnp.array([0.2, 0.9, 1.1]), jnp.array([3.9, 2.5, 2.3])),
    "dielectric from water": lambda: fresnel.Dielectric(1.0, 1.33),  # total internal reflection
}


CASES = [
    (kind, model, exponent)
    for kind in ("Coated", "Plastic")
    for model in MODELS
    for exponent in (None, 40.0)
    if kind == "Coated" or model.startswith("dielectric")  # Plastic needs a Dielectric
]


@pytest.mark.parametrize(("kind", "model", "exponent"), CASES)
def test_glsl_matches_the_jax_shader(ctx, cube, pixels, kind, model, exponent):
    fresnel = MODELS[model]()
    env = lighting.Environment(
        cube, specular=lighting.ChainPhong(4) if exponent else lighting.ExactPhong()
    )
    material = shading.Material(jnp.array([0.6, 0.4, 0.2]), 0.9, exponent, fresnel)
    shader = getattr(shading, kind)(material, env)
    n, v = pixels
    got = gls.shade(ctx, shader, v, n)
    want = np.asarray(shader.radiance(jnp.asarray(v, jnp.float32), jnp.asarray(n, jnp.float32)))
    assert got.shape == (N_PIXELS, 3)
    # The same float32 formulas and the same texture reads: measured within 1e-5 of the
    # largest value (HDR, up to ~30); 1e-4 leaves room for the quadrature's summation order.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4 * np.abs(want).max())


def _real_sh(l, m, d):  # noqa: E741
    """fresnelfit's real SH basis from SciPy's complex one (which has the Condon-Shortley
    phase (-1)^m, removed here)."""
    theta = np.arccos(np.clip(d[..., 2], -1, 1))
    phi = np.arctan2(d[..., 1], d[..., 0])
    y = special.sph_harm_y(l, abs(m), theta, phi)
    if m == 0:
        return y.real
    part = y.real if m > 0 else y.imag
    return math.sqrt(2) * (-1) ** m * part


def _sh_image(coeffs, factors, d):
    """``sum_lm factors[l] c_lm Y_lm(d)`` in float64: ``[n, C]``."""
    out = 0.0
    bands = len(factors) - 1
    for l in range(bands + 1):  # noqa: E741
        for m in range(-l, l + 1):
            out = out + factors[l] * np.outer(_real_sh(l, m, d), coeffs[l * (l + 1) + m])
    return out


def _funk_hecke(kernel, bands):
    """``A_l = 2 pi int_0^1 kernel(t) P_l(t) dt`` by adaptive quadrature, per channel."""

    def factor(l, c):  # noqa: E741
        value, _ = integrate.quad(lambda t: kernel(t)[c] * special.eval_legendre(l, t), 0, 1)
        return 2 * math.pi * value

    return np.array([[factor(l, c) for c in range(3)] for l in range(bands + 1)])  # noqa: E741


def test_coated_irradiance_is_the_sh_expansion(ctx, cube, pixels):
    """With F = 0 (a relative IOR of exactly 1) Coated is kd E(n) / pi: E from the map's SH
    coefficients and the clamped cosine's Funk-Hecke factors, computed here independently."""
    bands = 4
    env = lighting.Environment(cube, irradiance=lighting.SHIrradiance(bands))
    kd = np.array([0.6, 0.4, 0.2])
    shader = shading.Coated(
        shading.Material(jnp.asarray(kd), 1.0, None, fresnel.Dielectric(1.0)), env
    )
    n, v = pixels
    got = gls.shade(ctx, shader, v, n)
    factors = _funk_hecke(lambda t: np.full(3, t), bands)  # pi, 2 pi / 3, pi / 4, 0, -pi / 24
    np.testing.assert_allclose(
        factors[:, 0], [math.pi, 2 * math.pi / 3, math.pi / 4, 0, -math.pi / 24], atol=1e-12
    )
    coeffs = np.asarray(env.irradiance_state, np.float64)
    want = kd * _sh_image(coeffs, factors[:, 0], n) / math.pi
    # float32 SH recurrences and sums of 25 terms of a map up to ~30: 1e-5 of the peak.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())


def test_plastic_diffuse_term_is_the_fresnel_weighted_expansion(ctx, cube, pixels):
    """Plastic with ks = 0: kd / (eta^2 (1 - F_dr)) (1 - F(n.v)) G(n) / pi, with G's band
    factors integrated here by SciPy from the float64 amplitude Fresnel equations."""
    bands = 2
    ior = 1.5
    env = lighting.Environment(cube, irradiance=lighting.SHIrradiance(bands))
    kd = np.array([0.6, 0.4, 0.2])
    material = shading.Material(jnp.asarray(kd), 0.0, None, fresnel.Dielectric(ior))
    shader = shading.Plastic(material, env)
    n, v = pixels
    got = gls.shade(ctx, shader, v, n)
    factors = _funk_hecke(lambda t: np.full(3, (1 - ref.dielectric(t, ior)) * t), bands)
    g = _sh_image(np.asarray(env.irradiance_state, np.float64), factors[:, 0], n)
    e = 1 / ior  # Mitsuba's fit of F_dr(e) for e < 1: Egan and Hilgeman's (0.596811 at 1/1.5)
    fdr = -1.4399 * e * e + 0.7099 * e + 0.6681 + 0.0636 / e
    cos = np.clip(np.sum(n * v, -1), 0, 1)
    scale = 1 / (ior * ior * (1 - fdr))
    want = kd * scale * (1 - ref.dielectric(cos, ior))[:, None] * g / math.pi
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())


def test_what_glsl_shading_does_not_support_is_refused(ctx, cube):
    latlong = envmap.LatLong(np.ones((8, 16, 3), np.float32))
    material = shading.Material(0.5)
    with pytest.raises(TypeError, match="Coated or Plastic"):
        gls.GLShading(ctx, lambda n, v: n)
    with pytest.raises(ValueError, match="CubeMap"):
        gls.GLShading(ctx, shading.Coated(material, lighting.Environment(latlong)))
    with pytest.raises(ValueError, match="bands <= 8"):
        gls.GLShading(
            ctx,
            shading.Coated(
                material, lighting.Environment(cube, irradiance=lighting.SHIrradiance(9))
            ),
        )
    with pytest.raises(ValueError, match="Dielectric, Schlick and Conductor"):
        f82 = shading.Material(0.5, fresnel=fresnel.F82Tint(0.9, 0.8))
        gls.GLShading(ctx, shading.Coated(f82, lighting.Environment(cube)))
    with pytest.raises(ValueError, match="must have shape"):
        gls.shade(
            ctx, shading.Coated(material, lighting.Environment(cube)), np.ones(3), np.ones((4, 2))
        )
    with pytest.raises(ValueError, match="non-zero"):
        gls.shade(
            ctx, shading.Coated(material, lighting.Environment(cube)), np.zeros(3), np.ones(3)
        )
    assert ctx.error == "GL_NO_ERROR"
