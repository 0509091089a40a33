"""Tests of fresnelfit.shading: reflection geometry, Fresnel models, environments and shaders.

Small fixed shapes throughout (cube maps of 6 x 16^2 texels, a few hundred directions) so that
everything compiles and runs in seconds.  References are independent: closed forms in NumPy,
the amplitude-equation Fresnel of ``fresnel_reference`` and mpmath quadratures.
"""

from __future__ import annotations

import math

import equinox as eqx
import fresnel_reference as ref
import jax
import jax.numpy as jnp
import mpmath
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fresnelfit import fresnel, lighting, sh, shading
from fresnelfit.envmap import CubeMap

N = 16  # cube face size


def _unit_rows(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _front_pairs(rng, n):
    """Unit normals and unit views with n . v > 0 (front-facing pixels)."""
    nrm = _unit_rows(rng, n)
    v = _unit_rows(rng, n)
    v = np.where(
        (np.sum(nrm * v, axis=1) < 0)[:, None], v - 2 * np.sum(nrm * v, 1)[:, None] * nrm, v
    )
    return nrm, v


_UNIFORM: dict = {}


def _uniform_env(**kw):
    """A uniform environment of radiance 1 (cached: building a chain takes seconds)."""
    key = tuple(sorted(kw.items()))
    if key not in _UNIFORM:
        strategies = {"irradiance": lighting.IRRADIANCE, "specular": lighting.SPECULAR}
        kw = {k: strategies[k][name]() for k, name in kw.items()}  # by the registry's names
        _UNIFORM[key] = lighting.Environment(CubeMap(np.ones((6, N, N, 3), np.float32)), **kw)
    return _UNIFORM[key]


def _low_band_map(rng, bands=2, channels=3):
    """A smooth positive map: a random SH expansion up to ``bands`` tabulated on a cube."""
    dirs = np.asarray(CubeMap(np.zeros((6, N, N, 1))).texel_directions(), np.float64)
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    y = np.asarray(sh.basis(jnp.asarray(dirs, jnp.float32), bands), np.float64)
    coeffs = 0.15 * rng.normal(size=(y.shape[-1], channels))
    coeffs[0] = 1.0 / 0.282095  # mean radiance about 1: the random bands stay well above zero
    faces = y @ coeffs
    assert faces.min() > 0
    return CubeMap(faces.astype(np.float32))


def _random_map(rng, channels=3):
    return CubeMap(rng.uniform(0.2, 2.0, size=(6, N, N, channels)).astype(np.float32))


FRESNEL_MODELS = {
    "dielectric": lambda: fresnel.Dielectric(1.5),
    "dielectric_rgb": lambda: fresnel.Dielectric([1.4, 1.5, 1.7]),
    "schlick": lambda: fresnel.Schlick(0.04),
    "schlick_from_ior": lambda: fresnel.Schlick.from_ior(1.33),
    "schlick_transmitted": lambda: fresnel.SchlickTransmitted(1.5),
    "schlick_transmitted_inside": lambda: fresnel.SchlickTransmitted(1.0, 1.5),
    "conductor": lambda: fresnel.Conductor([0.2, 0.9, 1.1], [3.9, 2.4, 2.2]),
    "f82": lambda: fresnel.F82Tint([0.9, 0.7, 0.5], [0.8, 0.9, 1.0]),
    "f82_from_conductor": lambda: fresnel.F82Tint.from_conductor([0.2, 0.9, 1.1], [3.9, 2.4, 2.2]),
    "constant": lambda: fresnel.ConstantFresnel(0.3),
    "mirror": lambda: fresnel.ConstantFresnel(1.0),
}


# ---- reflect / refract ----------------------------------------------------------------------


def test_reflect_closed_form():
    # 45 degrees in the xz plane: v = (-1, 0, 1)/sqrt2 about n = z reflects to (1, 0, 1)/sqrt2.
    s = 1 / math.sqrt(2)
    r = shading.reflect(jnp.array([-s, 0.0, s]), jnp.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(r, [s, 0, s], atol=1e-7)
    # Normal incidence reflects onto itself; non-unit inputs are normalized.
    np.testing.assert_allclose(shading.reflect([0, 0, 3.0], [0, 0, 0.5]), [0, 0, 1], atol=1e-7)


unit_vec = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(
    lambda t: 0.1 < np.linalg.norm(t)
)


@given(unit_vec, unit_vec)
def test_reflect_invariants(v, n):
    v = np.asarray(v) / np.linalg.norm(v)
    n = np.asarray(n) / np.linalg.norm(n)
    r = np.asarray(shading.reflect(v, n), np.float64)
    # float32 arithmetic on unit inputs: a few ulps of 1.
    assert abs(np.linalg.norm(r) - 1) < 1e-6
    assert abs(r @ n - v @ n) < 1e-6  # equal angles with the normal
    # r + v is along n (coplanar, on opposite sides): its cross product with n vanishes.
    np.testing.assert_allclose(np.cross(r + v, n), 0, atol=2e-6)


def test_refract_closed_form():
    # Normal incidence passes straight through; 30 degrees into glass obeys Snell exactly.
    t, tir = shading.refract([0.0, 0, 1], [0.0, 0, 1], 1.5)
    np.testing.assert_allclose(t, [0, 0, -1], atol=1e-7)
    assert not bool(tir)
    th = math.radians(30)
    v = [-math.sin(th), 0.0, math.cos(th)]
    t, tir = shading.refract(v, [0.0, 0, 1], 1.5)
    sin_t = math.sin(th) / 1.5
    np.testing.assert_allclose(t, [sin_t, 0, -math.sqrt(1 - sin_t**2)], atol=1e-6)
    # From glass to air beyond the critical angle (41.8 deg): total internal reflection, and
    # the returned direction is the mirror direction.
    th = math.radians(60)
    v = [-math.sin(th), 0.0, math.cos(th)]
    t, tir = shading.refract(v, [0.0, 0, 1], 1 / 1.5)
    assert bool(tir)
    np.testing.assert_allclose(t, shading.reflect(v, [0.0, 0, 1]), atol=1e-7)


@given(
    st.floats(0.0, 1.0),
    st.floats(0.0, 2 * math.pi),
    st.floats(0.3, 3.0),
)
def test_refract_snell(cos_v, phi, eta):
    n = np.array([0.0, 0.0, 1.0])
    sin_v = math.sqrt(1 - cos_v**2)
    v = np.array([sin_v * math.cos(phi), sin_v * math.sin(phi), cos_v])
    t, tir = shading.refract(v, n, eta)
    t = np.asarray(t, np.float64)
    assert abs(np.linalg.norm(t) - 1) < 2e-6
    sin_t = sin_v / eta
    # The flag is set iff sin_t > 1 (away from the float32 rounding of the boundary).
    if abs(sin_t - 1) > 1e-5:
        assert bool(tir) == (sin_t > 1)
    if not bool(tir):
        assert t @ n <= 1e-7  # transmitted: on the far side
        # |t x n| = sin_t: the sine ratio is eta (checked as a product: no division by ~0).
        assert abs(np.linalg.norm(np.cross(t, n)) * eta - sin_v) < 5e-6 * max(1, eta)
        # coplanar with v and n, and on the other side of n from v
        assert abs(np.cross(v, n) @ t) < 2e-6
        if sin_v > 1e-3:
            assert (t @ v - (t @ n) * (v @ n)) <= 1e-6
    else:
        np.testing.assert_allclose(t, np.asarray(shading.reflect(v, n)), atol=1e-6)


def test_refract_gradient_finite_at_critical_angle():
    # eta = 1/1.5, sin_v exactly at the critical angle (k = 0): gradients are finite.
    n = jnp.array([0.0, 0.0, 1.0])

    def f(e, c):
        v = jnp.stack([jnp.sqrt(1 - c * c), 0.0, c])
        return jnp.sum(shading.refract(v, n, e)[0])

    c = jnp.float32(math.sqrt(1 - (1 / 1.5) ** 2))
    g = jax.grad(f, argnums=(0, 1))(jnp.float32(1 / 1.5), c)
    assert all(np.isfinite(x) for x in g)


# ---- Fresnel models -------------------------------------------------------------------------


COS = np.linspace(0.0, 1.0, 33, dtype=np.float32)


@pytest.mark.parametrize(
    "model, fn",
    [
        (fresnel.Dielectric(1.5, 1.2), lambda c: fresnel.exact(c, 1.5, 1.2)),
        (fresnel.Schlick(0.04), lambda c: fresnel.schlick(c, 0.04)),
        (fresnel.SchlickTransmitted(1.0, 1.5), lambda c: fresnel.schlick_ior(c, 1.0, 1.5)),
        (
            fresnel.Conductor([0.2, 0.9, 1.1], [3.9, 2.4, 2.2]),
            lambda c: fresnel.conductor(c, np.array([0.2, 0.9, 1.1]), np.array([3.9, 2.4, 2.2])),
        ),
        (
            fresnel.F82Tint([0.9, 0.7, 0.5], [0.8, 0.9, 1.0]),
            lambda c: fresnel.f82_tint(c, np.array([0.9, 0.7, 0.5]), np.array([0.8, 0.9, 1.0])),
        ),
        (
            fresnel.ConstantFresnel([0.2, 0.5, 1.0]),
            lambda c: np.float32([0.2, 0.5, 1.0]) + 0 * c,
        ),
    ],
    ids=["dielectric", "schlick", "schlick_ior", "conductor", "f82", "constant"],
)
def test_fresnel_models_equal_functions(model, fn):
    c = COS[:, None]  # per-channel models broadcast to [33, C]
    np.testing.assert_array_equal(model(c), fn(c))


def test_dielectric_matches_independent_reference():
    # The amplitude equations in float64; the lecture form in float32 is within 1e-6.
    np.testing.assert_allclose(fresnel.Dielectric(1.5)(COS), ref.dielectric(COS, 1.5), atol=1e-6)


def test_from_ior_and_from_conductor():
    np.testing.assert_array_equal(
        fresnel.Schlick.from_ior(1.7, 1.1).r0, fresnel.r0_from_ior(1.7, 1.1)
    )
    np.testing.assert_allclose(fresnel.Schlick.from_ior(1.5).r0, 0.04, rtol=1e-6)
    r0, tint = fresnel.f82_tint_from_conductor(np.array([0.2, 1.1]), np.array([3.9, 2.2]))
    m = fresnel.F82Tint.from_conductor(np.array([0.2, 1.1]), np.array([3.9, 2.2]))
    np.testing.assert_array_equal(m.r0, r0)
    np.testing.assert_array_equal(m.tint, tint)


def test_fresnel_diffuse_reflectance():
    # Mitsuba's fit at 1/1.5 (the internal reflectance of plastic with eta = 1.5).
    assert abs(float(fresnel.diffuse_reflectance(1 / 1.5)) - 0.596811) < 2e-6
    # The quadrature 2 int_0^1 F(mu; 1/eta) mu dmu differs from it by 0.08%: the documented
    # reason for matching Mitsuba's fit rather than integrating.
    quad = 2 * mpmath.quad(
        lambda mu: ref.dielectric_mp(mu, 1, 1.5) * mu, [0, math.sqrt(1 - 1 / 1.5**2), 1]
    )
    # (0.5963458 by mpmath, also from reciprocity 1 - (1 - F_dr,ext(eta)) / eta^2; the 0.596352
    # quoted in the conventions is off in the 6th digit.)
    assert abs(float(quad) - 0.596346) < 1e-6
    assert abs(float(fresnel.diffuse_reflectance(1 / 1.5)) - float(quad)) > 4e-4
    # d'Eon-Irving branch (eta >= 1): within the fit's stated 0.1% of the quadrature in [1, 2].
    for eta in (1.2, 1.5, 2.0):
        q = float(2 * mpmath.quad(lambda mu, eta=eta: ref.dielectric_mp(mu, eta) * mu, [0, 1]))
        assert abs(float(fresnel.diffuse_reflectance(eta)) - q) < 1e-3 * q + 1e-5


# ---- environment ----------------------------------------------------------------------------


def test_environment_irradiance_methods_agree(rng):
    env_map = _low_band_map(rng)
    n = _unit_rows(rng, 200)
    e_sh = lighting.Environment(env_map).irradiance(n)
    e_brute = lighting.Environment(env_map, irradiance=lighting.BruteIrradiance()).irradiance(n)
    # The map is band-limited to 2, so bands-2 SH irradiance is exact up to the cube's
    # quadrature of a smooth integrand; the brute sum's midpoint rule over the kink of
    # max(0, cos) at the horizon on 16^2 faces is the larger error: 1.4e-4 relative measured
    # for a uniform map, up to 8e-4 on this one.
    np.testing.assert_allclose(e_sh, e_brute, rtol=1.5e-3)


def test_weighted_irradiance_with_unit_weight_is_irradiance(rng):
    env_map = _low_band_map(rng)
    n = _unit_rows(rng, 100)
    one = lambda c: jnp.ones((*c.shape, 1))  # noqa: E731
    for method in ("sh", "brute"):
        strategy = lighting.SHIrradiance(4) if method == "sh" else lighting.BruteIrradiance()
        env = lighting.Environment(env_map, irradiance=strategy)
        # SH: the Gauss-Legendre Funk-Hecke factors of max(c, 0) equal Ramamoorthi-Hanrahan's
        # closed form (float32: 1e-5); brute: the same texel sum as prefilter.irradiance_at.
        np.testing.assert_allclose(env.weighted_irradiance(n, one), env.irradiance(n), rtol=2e-5)


def test_plastic_sh_vs_brute(rng):
    # Fresnel-weighted irradiance G(n) = int (1 - F(c)) L c on a smooth band-2 map: the SH
    # convolution (any bands >= 2 is then exact but for the projection's quadrature) against
    # the brute texel sum; tolerance as for plain irradiance (the midpoint rule over the kink
    # at the horizon on 16^2 faces, up to 8e-4 relative).
    env_map = _low_band_map(rng)
    n = _unit_rows(rng, 200)
    mat = shading.Material(0.5, fresnel=fresnel.Dielectric([1.3, 1.5, 1.8]))
    g_sh = shading.Plastic(mat, lighting.Environment(env_map)).fresnel_weighted_irradiance(n)
    g_brute = shading.Plastic(
        mat, lighting.Environment(env_map, irradiance=lighting.BruteIrradiance())
    ).fresnel_weighted_irradiance(n)
    np.testing.assert_allclose(g_sh, g_brute, rtol=1.5e-3)
    # and the weight matters: G is visibly below the plain irradiance (by ~F_dr,ext ~ 9%)
    e = lighting.Environment(env_map).irradiance(n)
    assert np.all(np.asarray(g_sh) < 0.95 * np.asarray(e))


def test_plastic_sh_truncation_on_random_map(rng):
    # A texel-noise map has all bands; the bands-2 SH convolution misses the kernel's bands > 2,
    # whose Funk-Hecke factors are below 0.1 of A_0 (as for the clamped cosine, A_4/A_0 =
    # -1/24): the error is a few percent at most of the mean.
    env_map = _random_map(rng)
    n = _unit_rows(rng, 100)
    mat = shading.Material(0.5)
    g_sh = shading.Plastic(
        mat, lighting.Environment(env_map, irradiance=lighting.SHIrradiance(6))
    ).fresnel_weighted_irradiance(n)
    g_brute = shading.Plastic(
        mat, lighting.Environment(env_map, irradiance=lighting.BruteIrradiance())
    ).fresnel_weighted_irradiance(n)
    np.testing.assert_allclose(g_sh, g_brute, rtol=0.03)


# ---- white furnace, Fresnel switch, mirror --------------------------------------------------


@pytest.mark.parametrize("name", sorted(FRESNEL_MODELS))
@pytest.mark.parametrize("specular, exponent", [("exact", 20.0), ("chain", 20.0), ("exact", None)])
def test_coated_white_furnace(name, specular, exponent, rng):
    env = _uniform_env(specular=specular)
    nrm = _unit_rows(rng, 64)
    v = _unit_rows(rng, 64)  # back-facing pixels included (they are grazing: F = 1)
    model = FRESNEL_MODELS[name]()
    out = shading.Coated(shading.Material(1.0, 1.0, exponent, model), env).radiance(v, nrm)
    # SH irradiance of a constant map is pi up to float32 rounding of the projection; the
    # normalized Phong lobe and the chain keep a constant exactly: 1 to 1e-5.
    np.testing.assert_allclose(out, 1.0, atol=1e-5)
    # kd = 0: F (ks = 1, S = 1 up to the float32 rounding of phong_at's 1536-term weighted
    # mean, measured 1.5e-6).
    out0 = shading.Coated(shading.Material(0.0, 1.0, exponent, model), env).radiance(v, nrm)
    cos = np.clip(np.sum(nrm * v, axis=1), 0, 1).astype(np.float32)
    f = np.broadcast_to(model(cos[:, None]), out0.shape)
    np.testing.assert_allclose(out0, f, atol=4e-6)


def test_plastic_white_furnace_closed_form(rng):
    # Uniform L = 1: the hemisphere integral is 2 pi int_0^1 (1 - F(mu)) mu dmu = pi (1 - F_dr,ext)
    # (mpmath), so L_o = F ks + kd (1 - F) (1 - F_dr,ext) / (eta^2 (1 - F_dr,int)), with F_dr,int
    # Mitsuba's fit at 1/eta written out here from its published constants.
    eta, kd, ks = 1.5, 0.6, 0.9
    fdr_ext = float(2 * mpmath.quad(lambda mu: ref.dielectric_mp(mu, eta) * mu, [0, 1]))
    x = eta  # Egan-Hilgeman in the variable 1/eta' with eta' = 1/eta < 1
    e1 = 1 / eta
    fdr_int = -1.4399 * e1**2 + 0.7099 * e1 + 0.6681 + 0.0636 * x
    nrm, v = _front_pairs(rng, 64)
    cos = np.sum(nrm * v, axis=1)
    f = ref.dielectric(cos, eta)[:, None]
    expect = f * ks + kd * (1 - f) * (1 - fdr_ext) / (eta**2 * (1 - fdr_int))
    for method in ("sh", "brute"):
        env = _uniform_env(irradiance=method)
        out = shading.Plastic(
            shading.Material(kd, ks, None, fresnel.Dielectric(eta)), env
        ).radiance(v, nrm)
        # sh: the 64-point Gauss-Legendre A_0 of a smooth kernel is exact to float32 (1e-5);
        # brute: the cube midpoint rule over the horizon kink, 2e-4 relative (as irradiance).
        np.testing.assert_allclose(
            out, np.broadcast_to(expect, out.shape), rtol=1e-5 if method == "sh" else 3e-4
        )


@pytest.mark.parametrize("exponent", [None, 30.0])
def test_fresnel_switch(exponent, rng):
    env = lighting.Environment(_random_map(rng))
    nrm, v = _front_pairs(rng, 100)
    mat = shading.Material([0.3, 0.5, 0.7], [0.9, 0.8, 1.0], exponent, fresnel.Dielectric(1.5))
    exact = shading.Coated(mat, env)
    schl = shading.Coated(eqx.tree_at(lambda m: m.fresnel, mat, fresnel.Schlick.from_ior(1.5)), env)
    r = shading.reflect(v, nrm)
    big_e = env.irradiance(nrm)
    s = env.specular(r, exponent)
    cos = np.sum(nrm * v, axis=1)[:, None].astype(np.float32)
    df = fresnel.exact(cos, 1.5) - fresnel.schlick(cos, fresnel.r0_from_ior(1.5))
    expect = (mat.ks * s - mat.kd * big_e / math.pi) * df
    # float32 rounding of two results of size ~1: 1e-6 absolute.
    np.testing.assert_allclose(exact.radiance(v, nrm) - schl.radiance(v, nrm), expect, atol=1e-6)


def test_mirror(rng):
    env = lighting.Environment(_random_map(rng))
    nrm, v = _front_pairs(rng, 100)
    out = shading.Coated(
        shading.Material(0.0, 1.0, None, fresnel.ConstantFresnel(1.0)), env
    ).radiance(v, nrm)
    np.testing.assert_array_equal(out, env.radiance(shading.reflect(v, nrm)))


def test_plastic_with_zero_kd_is_fresnel_mirror(rng):
    # CONVENTIONS: Mitsuba plastic with diffuse 0 is exactly F(c_v; eta) L(r).
    env = lighting.Environment(_random_map(rng))
    nrm, v = _front_pairs(rng, 100)
    out = shading.Plastic(shading.Material(0.0, 1.0, None, fresnel.Dielectric(1.5)), env).radiance(
        v, nrm
    )
    cos = np.sum(nrm * v, axis=1)
    expect = ref.dielectric(cos, 1.5)[:, None] * np.asarray(env.radiance(shading.reflect(v, nrm)))
    np.testing.assert_allclose(out, expect, rtol=1e-5, atol=1e-6)


def test_buffers(rng):
    env = _uniform_env()
    nrm, v = _front_pairs(rng, 20)
    shader = shading.Coated(shading.Material(0.5, fresnel=fresnel.Schlick(0.04)), env)
    b = shader.buffers(v, nrm)
    cos = np.sum(nrm * v, axis=1)
    np.testing.assert_allclose(b.cos_view, cos, atol=1e-6)
    np.testing.assert_allclose(b.reflection, shading.reflect(v, nrm), atol=1e-6)
    np.testing.assert_allclose(b.fresnel[:, 0], fresnel.schlick(np.float32(cos), 0.04), atol=1e-6)


# ---- gradients and tracing ------------------------------------------------------------------


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.x64
@pytest.mark.parametrize("shader_cls", [shading.Coated, shading.Plastic])
def test_material_gradients_fd_x64(shader_cls, rng):
    env = lighting.Environment(_random_map(rng))  # the map stays float32; the material is float64
    nrm, v = _front_pairs(rng, 50)
    w = rng.uniform(size=(50, 3))

    @jax.jit
    def loss(kd, ks, ior):
        mat = shading.Material(kd, ks, None, fresnel.Dielectric(ior))
        return jnp.sum(w * shader_cls(mat, env).radiance(v, nrm))

    x0 = (np.float64(0.4), np.float64(0.7), np.float64(1.45))
    grads = jax.grad(loss, argnums=(0, 1, 2))(*map(jnp.asarray, x0))
    for i, g in enumerate(grads):
        assert np.isfinite(g)

        def fi(x, i=i):
            args = list(x0)
            args[i] = x
            return float(loss(*map(jnp.asarray, args)))

        # float64 arithmetic, h = 1e-5: the central difference is good to ~1e-8 relative.
        np.testing.assert_allclose(g, _central(fi, x0[i], 1e-5), rtol=1e-6)


@pytest.mark.x64
def test_schlick_r0_gradient_fd_x64(rng):
    env = lighting.Environment(_random_map(rng))
    nrm, v = _front_pairs(rng, 50)

    @jax.jit
    def loss(r0):
        return jnp.sum(
            shading.Coated(shading.Material(0.4, 1.0, None, fresnel.Schlick(r0)), env).radiance(
                v, nrm
            )
        )

    g = jax.grad(loss)(jnp.float64(0.05))
    np.testing.assert_allclose(
        g, _central(lambda x: float(loss(jnp.float64(x))), 0.05, 1e-5), rtol=1e-6
    )


@pytest.mark.parametrize("specular", ["chain", "exact"])
def test_exponent_gradient_fd(specular, rng):
    # The specular lookups compute the exponent in float32 (prefilter), so this runs in float32:
    # s = 45 sits inside one chain segment (levels 64 and 32 of the 16^2 ladder), where the
    # value is a + b log2(s), and the exact lobe is smooth; h = 1 gives a truncation error
    # below 1e-3 relative and a rounding error ~1e-7 * |f| / h: rtol 1e-2.
    env = lighting.Environment(_random_map(rng), specular=lighting.SPECULAR[specular]())
    nrm, v = _front_pairs(rng, 40)

    @jax.jit
    def loss(s):
        return jnp.sum(
            shading.Coated(shading.Material(0.2, 1.0, s, fresnel.Dielectric(1.5)), env).radiance(
                v, nrm
            )
        )

    g = jax.grad(loss)(jnp.float32(45.0))
    fd = _central(lambda x: float(loss(jnp.float32(x))), 45.0, 1.0)
    assert np.isfinite(g) and abs(g) > 0
    np.testing.assert_allclose(g, fd, rtol=1e-2)


def test_no_recompilation_when_material_changes(rng):
    traces = []

    @eqx.filter_jit
    def render(shader, nrm, v):
        traces.append(1)  # runs only while tracing
        return shader.radiance(v, nrm)

    env = lighting.Environment(_random_map(rng), specular=lighting.ChainPhong())
    nrm, v = _front_pairs(rng, 30)
    outs = []
    for kd, ks, s, ior in [(0.2, 1.0, 30.0, 1.5), (0.6, 0.5, 200.0, 1.33), (0.9, 0.1, 5.0, 2.0)]:
        mat = shading.Material(kd, ks, s, fresnel.Dielectric(ior))
        outs.append(render(shading.Coated(mat, env), nrm, v))
    assert len(traces) == 1
    assert not np.allclose(outs[0], outs[1])
    # and the jitted result equals the eager one
    np.testing.assert_allclose(
        outs[2], shading.Coated(mat, env).radiance(v, nrm), rtol=1e-6, atol=1e-6
    )


def test_gradients_wrt_map_texels(rng):
    # The shaded value is linear in the map's texels, so <d out / d texels, texels> = out
    # (Euler's theorem for homogeneous functions of degree 1): an independent check that the
    # whole gradient reaches the texels through radiance, the exact lobe and brute irradiance,
    # and (building the Environment inside the function) through the SH coefficients.
    faces = jnp.asarray(_random_map(rng).faces)
    nrm, v = _front_pairs(rng, 20)

    def shade(faces, irradiance, exponent):
        env = lighting.Environment(CubeMap(faces), irradiance=lighting.IRRADIANCE[irradiance]())
        return jnp.sum(shading.Coated(shading.Material(0.5, 1.0, exponent), env).radiance(v, nrm))

    for irradiance, exponent in [("brute", None), ("brute", 20.0), ("sh", 20.0)]:
        val, g = jax.value_and_grad(shade)(faces, irradiance, exponent)
        assert np.all(np.isfinite(g))
        # float32 sums over ~1500 texels: 1e-5 relative.
        np.testing.assert_allclose(jnp.vdot(g, faces), val, rtol=1e-5)


def test_environment_through_jit_and_grad(rng):
    env = lighting.Environment(_random_map(rng), specular=lighting.ChainPhong())
    nrm, v = _front_pairs(rng, 20)
    mat = shading.Material(0.5, 1.0, 50.0)
    f = eqx.filter_jit(lambda e, m: shading.Plastic(m, e).radiance(v, nrm))
    np.testing.assert_allclose(
        f(env, mat), shading.Plastic(mat, env).radiance(v, nrm), rtol=1e-5, atol=1e-6
    )
    g = eqx.filter_jit(
        eqx.filter_grad(lambda m: jnp.sum(shading.Plastic(m, env).radiance(v, nrm)))
    )(mat)
    for leaf in jax.tree.leaves(g):
        assert np.all(np.isfinite(leaf))


# ---- bad input ------------------------------------------------------------------------------


def test_non_unit_inputs_are_normalized(rng):
    env = lighting.Environment(_random_map(rng))
    nrm, v = _front_pairs(rng, 20)
    shader = shading.Coated(shading.Material(0.5, 1.0, 10.0), env)
    np.testing.assert_allclose(
        shader.radiance(0.5 * v, 3 * nrm), shader.radiance(v, nrm), rtol=1e-5, atol=1e-6
    )


def test_bad_input():
    env = _uniform_env()
    shader = shading.Coated(shading.Material(0.5), env)
    n = np.array([[0.0, 0, 1]])
    with pytest.raises(ValueError, match="normal must be non-zero"):
        shader.radiance(n, np.zeros((1, 3)))
    with pytest.raises(ValueError, match="view must be finite"):
        shader.radiance(np.array([[np.nan, 0, 1]]), n)
    with pytest.raises(ValueError, match=r"normal must have shape \[..., 3\]"):
        shader.radiance(n, np.ones((4, 2)))
    with pytest.raises(ValueError, match=r"kd \(diffuse albedo\) must be in"):
        shading.Material(1.2)
    with pytest.raises(ValueError, match=r"ks \(specular colour\) must be in"):
        shading.Material(0.5, -0.1)
    with pytest.raises(ValueError, match=r"exponent \(a Phong exponent\) must be in"):
        shading.Material(0.5, exponent=-3.0)
    with pytest.raises(ValueError, match="exponent"):
        shading.Material(0.5, exponent=0.0)
    with pytest.raises(ValueError, match="exponent"):
        env.specular(n, -1.0)
    with pytest.raises(TypeError, match=r"specular must be a AbstractSpecular \(ExactPhong"):
        lighting.Environment(env.map, specular="mip")
    with pytest.raises(TypeError, match=r"irradiance must be a AbstractIrradiance"):
        lighting.Environment(env.map, irradiance="fast")
    # the former string options name the strategy that replaces them
    with pytest.raises(TypeError, match=r"specular=ChainPhong\(\) instead of specular='chain'"):
        lighting.Environment(env.map, specular="chain")
    with pytest.raises(TypeError, match=r"irradiance=BruteIrradiance\(\) instead"):
        lighting.Environment(env.map, irradiance="brute")
    with pytest.raises(ValueError, match="bands must be an integer from 0 to 32"):
        lighting.SHIrradiance(-1)
    with pytest.raises(ValueError, match="bands must be an integer from 0 to 32"):
        lighting.SHIrradiance(33)
    with pytest.raises(TypeError, match="map must be an environment map"):
        lighting.Environment(np.ones((6, 4, 4, 3)))
    with pytest.raises(ValueError, match="ior"):
        fresnel.Dielectric(-1.5)
    with pytest.raises(ValueError, match="r0"):
        fresnel.Schlick(1.5)
    with pytest.raises(ValueError, match="eta"):
        shading.refract(n, n, 0.0)
    with pytest.raises(TypeError, match="Plastic needs a Material whose fresnel is a Dielectric"):
        shading.Plastic(shading.Material(0.5, fresnel=fresnel.Schlick(0.04)), env)
    with pytest.raises(TypeError, match="environment must be an Environment"):
        shading.Coated(shading.Material(0.5), env.map)
    with pytest.raises(TypeError, match="fresnel must be a Fresnel model"):
        shading.Material(0.5, fresnel=1.5)
    with pytest.raises(ValueError, match="kd must be a scalar or have 3 channels"):
        shading.Coated(shading.Material([0.1, 0.2]), env)
    with pytest.raises(ValueError, match=r"fresnel.ior must be a scalar or have 3 channels"):
        shading.Coated(shading.Material(0.1, fresnel=fresnel.Conductor([1, 2, 3, 4], 1.0)), env)


def test_shading_does_not_import_raster_or_render():
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(shading))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names.add(node.module or "")
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    assert not any("raster" in x or "render" in x for x in names)


def test_weighted_brute_irradiance_beyond_one_chunk(rng):
    # More normals than one chunk (256): the chunked sum with weight 1 is the brute-force
    # irradiance of prefilter.irradiance_at (float32 sums over 6 x 8^2 texels: 1e-5 relative).
    env = lighting.Environment(_random_map(rng), irradiance=lighting.BruteIrradiance())
    n = rng.normal(size=(300, 3))
    one = env.weighted_irradiance(n, lambda c: jnp.ones((*c.shape, 1), c.dtype))
    np.testing.assert_allclose(one, env.irradiance(n), rtol=1e-5)
