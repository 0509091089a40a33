"""Tests of fresnelfit.fresnel against independent references and closed-form facts."""

from __future__ import annotations

import math

import fresnel_reference as ref
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from fresnelfit import fresnel as F

EPS32 = float(np.finfo(np.float32).eps)
EPS64 = float(np.finfo(np.float64).eps)
# float64 inputs compute in float64 only with JAX's 64-bit mode, which those cases turn on.
DTYPES = [np.float32, pytest.param(np.float64, marks=pytest.mark.x64, id="float64")]

# Relative IORs on both sides of the interface: entering water, glass and diamond from air, and
# leaving them (light coming from inside, total internal reflection past the critical angle).
SIDES = [(n, 1.0) for n in (1.33, 1.5, 2.4)] + [(1.0, n) for n in (1.33, 1.5, 2.4)]


def _cos_grid(n=4001):
    return np.linspace(0.0, 1.0, n)


# --------------------------------------------------------------------------------------------
# Against the amplitude equations (float64 NumPy) and mpmath


@pytest.mark.parametrize(("ior", "ior_outside"), SIDES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_exact_matches_amplitude_equations(ior, ior_outside, dtype):
    cos = _cos_grid().astype(dtype)
    got = np.asarray(F.exact(cos, dtype(ior), dtype(ior_outside)))
    assert got.dtype == dtype
    want = ref.dielectric(cos, dtype(ior), dtype(ior_outside))
    eps = float(np.finfo(dtype).eps)
    # Backward-error tolerance: the float32 result must be the exact reflectance of inputs at
    # most 8 ulps away, plus 1e-6 (float32) / 1e-14 (float64) for rounding of the output.  This
    # is ~1e-6 everywhere except within a few ulps of the critical angle, where the problem
    # itself is ill-conditioned (R has a square-root kink there).
    tol = ref.backward_error_tol(
        ref.dielectric,
        cos,
        (dtype(ior), dtype(ior_outside)),
        ulps=8,
        eps=eps,
        floor=1e-6 if dtype == np.float32 else 1e-14,
    )
    assert np.all(np.abs(got - want) <= tol), np.max(np.abs(got - want) - tol)
    if dtype == np.float32:
        # Away from the critical angle the plain 1e-6 absolute bound holds.  Near it R depends
        # on g = sqrt(g^2) with dR/dg^2 ~ 1/sqrt(cos - cos_c), and g^2 carries a float32 rounding
        # error of ~1e-7 absolute (a cancellation of two terms of order 1), so the error grows
        # as ~1e-7 / sqrt(cos - cos_c); 0.01 in cosine from the critical angle it is below 1e-6.
        ccos = math.sqrt(max(0.0, 1 - (ior / ior_outside) ** 2))
        away = np.abs(cos - ccos) > 1e-2
        assert np.max(np.abs(got - want)[away]) < 1e-6


@pytest.mark.x64
@pytest.mark.parametrize(("ior", "ior_outside"), SIDES)
def test_exact_sp_matches_amplitude_equations(ior, ior_outside):
    cos = _cos_grid().astype(np.float64)
    rs, rp = (
        np.asarray(x)
        for x in F.exact_sp(cos, ior=np.float64(ior), ior_outside=np.float64(ior_outside))
    )
    rs_ref, rp_ref = ref.dielectric_sp(cos, ior, ior_outside)
    for got, want, r in ((rs, rs_ref, "rs"), (rp, rp_ref, "rp")):
        tol = ref.backward_error_tol(
            lambda c, a, b, r=r: ref.dielectric_sp(c, a, b)[r == "rp"],
            cos,
            (ior, ior_outside),
            ulps=8,
            eps=EPS64,
            floor=1e-14,
        )
        assert np.all(np.abs(got - want) <= tol), r
    # (rs + rp) / 2 is the unpolarized reflectance computed by the lecture's formula.
    np.testing.assert_allclose(
        0.5 * (rs + rp), F.exact(cos, np.float64(ior), np.float64(ior_outside)), atol=1e-14
    )


MP_POINTS = [
    (1.0, 1.5, 1.0),
    (0.5, 1.5, 1.0),
    (0.1, 1.5, 1.0),
    (0.05, 2.4, 1.0),
    (0.9, 1.33, 1.0),
    (0.9, 1.0, 1.5),
    (0.8, 1.0, 1.5),
    (0.3, 1.0, 1.33),
    (0.95, 1.0, 2.4),
    (0.7, 1.2, 1.6),
]


@pytest.mark.x64
@pytest.mark.parametrize(("cos", "ior", "ior_outside"), MP_POINTS)
def test_exact_matches_mpmath(cos, ior, ior_outside):
    want = float(ref.dielectric_mp(cos, ior, ior_outside))
    got64 = float(F.exact(np.float64(cos), np.float64(ior), np.float64(ior_outside)))
    # float64: a few ulps of the inputs times the condition number stays below 1e-14 here.
    assert abs(got64 - want) < 1e-14
    # float32 inputs are not exactly the decimal values: compare with mpmath at the rounded
    # float32 inputs, to the 1e-6 that float32 arithmetic allows.
    c32, n32, o32 = (np.float32(x) for x in (cos, ior, ior_outside))
    want32 = float(ref.dielectric_mp(float(c32), float(n32), float(o32)))
    assert abs(float(F.exact(c32, n32, o32)) - want32) < 1e-6


@pytest.mark.x64
@pytest.mark.parametrize(
    ("eta", "k"), [(0.2, 3.0), (1.0, 6.7), (1.5, 2.0), (0.05, 4.2), (2.5, 0.3)]
)
def test_conductor_matches_complex_amplitudes(eta, k):
    cos = _cos_grid()
    got64 = np.asarray(F.conductor(cos, np.float64(eta), np.float64(k)))
    np.testing.assert_allclose(got64, ref.conductor(cos, eta, k), atol=1e-13)
    got32 = np.asarray(F.conductor(cos.astype(np.float32), np.float32(eta), np.float32(k)))
    assert got32.dtype == np.float32
    # float32: ~1e-6 absolute (a few ulps of values of order 1, through ~10 operations).
    np.testing.assert_allclose(
        got32, ref.conductor(cos.astype(np.float32), np.float32(eta), np.float32(k)), atol=2e-6
    )
    for c in (0.0, 0.3, 0.9, 1.0):
        want = float(ref.conductor_mp(c, eta, k))
        assert abs(float(F.conductor(np.float64(c), np.float64(eta), np.float64(k))) - want) < 1e-14


# --------------------------------------------------------------------------------------------
# Closed-form facts


@pytest.mark.x64
@pytest.mark.parametrize(("ior", "ior_outside"), [*SIDES, (1.2, 1.7), (3.0, 1.5)])
def test_normal_incidence_is_r0(ior, ior_outside):
    r0 = ((ior - ior_outside) / (ior + ior_outside)) ** 2
    assert float(
        F.exact(np.float64(1.0), np.float64(ior), np.float64(ior_outside))
    ) == pytest.approx(r0, abs=1e-15)
    assert float(F.r0_from_ior(np.float64(ior), np.float64(ior_outside))) == pytest.approx(
        r0, abs=1e-15
    )
    assert float(F.exact(1.0, 1.5)) == pytest.approx(0.04, abs=1e-7)


@pytest.mark.x64
@pytest.mark.parametrize(("ior", "ior_outside"), [*SIDES, (1.0001, 1.0), (0.9999, 1.0)])
def test_grazing_is_one(ior, ior_outside):
    for fn in (F.exact, F.schlick_ior):
        assert float(fn(0.0, ior, ior_outside)) == 1.0
    rs, rp = F.exact_sp(0.0, ior, ior_outside)
    assert float(rs) == 1.0 and float(rp) == 1.0


def test_relative_ior_one_reflects_nothing():
    cos = np.linspace(0.0, 1.0, 101)  # grazing (cos = 0) included
    for ior, out in ((1.0, 1.0), (1.5, 1.5), (2.4, 2.4)):
        assert np.all(np.asarray(F.exact(cos, ior, out)) == 0.0)
        assert all(np.all(np.asarray(x) == 0.0) for x in F.exact_sp(cos, ior, out))
        assert np.all(np.asarray(F.conductor(cos, ior / out, 0.0, 1.0 / out * out)) <= 1e-7)


@pytest.mark.x64
@pytest.mark.parametrize("ior", [1.33, 1.5, 2.4])
def test_brewster_angle(ior):
    cb = F.brewster_cos(np.float64(ior))
    assert float(cb) == pytest.approx(math.cos(math.atan(ior)), abs=1e-15)
    rs, rp = F.exact_sp(cb, np.float64(ior))
    assert abs(float(rp)) < 1e-28
    _, rp32 = F.exact_sp(F.brewster_cos(ior), ior)
    assert abs(float(rp32)) < 1e-12
    # At Brewster's angle theta_i + theta_t = 90 degrees, so cos(theta_t) = sin(theta_i) and
    # r_s = (cos_i - n sin_i)/(cos_i + n sin_i) with tan(theta_i) = n: Rs = ((n^2-1)/(n^2+1))^2
    # (0.147929 for n = 1.5).
    assert float(rs) == pytest.approx(((ior**2 - 1) / (ior**2 + 1)) ** 2, rel=1e-14)
    # Inside the medium Brewster's angle is atan(1/n) and rp vanishes there too.
    cbi = F.brewster_cos(np.float64(1.0), np.float64(ior))
    assert abs(float(F.exact_sp(cbi, np.float64(1.0), np.float64(ior))[1])) < 1e-28


@pytest.mark.x64
@pytest.mark.parametrize("ior", [1.33, 1.5, 2.4])
def test_total_internal_reflection(ior):
    cc = float(F.critical_cos(np.float64(1.0), np.float64(ior)))
    assert cc == pytest.approx(math.cos(math.asin(1 / ior)), abs=1e-15)
    # sin(theta_c) = 1/n from Snell's law with theta_t = 90 degrees: asin(2/3) = 41.8103 degrees.
    assert math.sin(math.acos(cc)) == pytest.approx(1 / ior, rel=1e-14)
    cos = np.linspace(0.0, cc, 200, endpoint=False)
    for dtype in (np.float32, np.float64):
        c = cos.astype(dtype)
        assert np.all(np.asarray(F.exact(c, dtype(1.0), dtype(ior))) == 1.0)
        assert np.all(np.asarray(F.schlick_ior(c, dtype(1.0), dtype(ior))) == 1.0)
    past = np.linspace(cc + 1e-3, 1.0, 200)
    assert np.all(np.asarray(F.exact(past, np.float64(1.0), np.float64(ior))) < 1.0)
    # Entering the denser medium there is no critical angle.
    assert float(F.critical_cos(ior)) == 0.0


@pytest.mark.x64
def test_schlick_closed_forms():
    r0 = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(F.schlick(1.0, r0), r0, atol=1e-7)
    np.testing.assert_array_equal(F.schlick(0.0, r0), np.ones_like(r0))
    # (1 - cos)^5 at cos = 1/2 is 1/32.
    np.testing.assert_allclose(F.schlick(0.5, np.float64(0.04)), 0.04 + 0.96 / 32, atol=1e-15)


@pytest.mark.x64
def test_schlick_ior_outside_is_plain_schlick_and_continuous_at_critical():
    cos = np.linspace(0, 1, 1001)
    for n in (1.33, 1.5, 2.4):
        np.testing.assert_allclose(
            F.schlick_ior(cos, np.float64(n)),
            F.schlick(cos, F.r0_from_ior(np.float64(n))),
            atol=1e-15,
        )
        # Inside, it is Schlick of the transmitted cosine: symmetric with the outside curve.
        cc = float(F.critical_cos(np.float64(1.0), np.float64(n)))
        ci = np.linspace(cc + 1e-9, 1, 500)
        cos_t = np.sqrt(1 - n**2 * (1 - ci**2))
        np.testing.assert_allclose(
            F.schlick_ior(ci, np.float64(1.0), np.float64(n)),
            F.schlick(cos_t, F.r0_from_ior(np.float64(n))),
            atol=1e-12,
        )
        # 1e-14 past the critical cosine cos_t ~ sqrt(2 n^2 cos_c 1e-14) ~ 2e-7: R within 1e-5 of 1.
        just_past = float(F.schlick_ior(np.float64(cc + 1e-14), np.float64(1.0), np.float64(n)))
        assert just_past == pytest.approx(1.0, abs=1e-5)


@pytest.mark.x64
@pytest.mark.parametrize("ior_outside", [1.0, 1.33, 2.0])
def test_ior_r0_round_trip(ior_outside):
    n = ior_outside * np.linspace(1.0, 5.0, 41)
    r0 = F.r0_from_ior(n, np.float64(ior_outside))
    np.testing.assert_allclose(F.ior_from_r0(r0, np.float64(ior_outside)), n, rtol=1e-12)
    # The other root of r0_from_ior is ior_outside^2 / ior.
    np.testing.assert_allclose(
        F.r0_from_ior(ior_outside**2 / n, np.float64(ior_outside)), r0, atol=1e-15
    )
    assert float(F.ior_from_r0(0.04)) == pytest.approx(1.5, rel=1e-6)


@pytest.mark.x64
def test_conductor_normal_incidence_closed_form():
    eta = np.array([0.2, 1.0, 1.5, 0.05, 2.5])
    k = np.array([3.0, 6.7, 2.0, 4.2, 0.0])
    want = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)
    np.testing.assert_allclose(F.conductor(1.0, eta, k), want, atol=1e-15)


@pytest.mark.x64
def test_conductor_without_extinction_is_dielectric():
    cos = np.linspace(0, 1, 1001)
    for eta in (0.5, 0.8, 1.33, 1.5, 2.4):
        np.testing.assert_allclose(
            F.conductor(cos, np.float64(eta), np.float64(0.0)),
            F.exact(cos, np.float64(eta)),
            atol=1e-12,
        )
    # ior_outside scales the complex IOR.
    np.testing.assert_allclose(
        F.conductor(cos, np.float64(0.4), np.float64(3.0), np.float64(1.33)),
        ref.conductor(cos, 0.4 / 1.33, 3.0 / 1.33),
        atol=1e-13,
    )


@pytest.mark.x64
def test_f82_tint_and_lazanyi():
    cos = np.linspace(0, 1, 1001)
    for eta, k in ((0.2, 3.0), (1.0, 6.7), (1.5, 2.0)):
        e, kk = np.float64(eta), np.float64(k)
        r0, tint = F.f82_tint_from_conductor(e, kk)
        # Exact at normal incidence and at cos = 1/7 by construction.
        assert float(F.f82_tint(1.0, r0, tint)) == pytest.approx(
            float(F.conductor(1.0, e, kk)), abs=1e-14
        )
        assert float(F.f82_tint(np.float64(F.F82_COS), r0, tint)) == pytest.approx(
            float(F.conductor(np.float64(F.F82_COS), e, kk)), abs=1e-14
        )
        # ... and 1 at grazing.
        assert float(F.f82_tint(0.0, r0, tint)) == 1.0
        # tint = 1 is plain Schlick; lazanyi with a = 0 is Schlick with R0 of the complex IOR.
        np.testing.assert_allclose(F.f82_tint(cos, r0, 1.0), F.schlick(cos, r0), atol=1e-15)
        np.testing.assert_allclose(F.lazanyi(cos, e, kk), F.schlick(cos, r0), atol=1e-14)
        # F82-tint is much closer to exact than Schlick for these metals.
        exact = np.asarray(F.conductor(cos, e, kk))
        err_f82 = np.max(np.abs(np.asarray(F.f82_tint(cos, r0, tint)) - exact))
        err_schlick = np.max(np.abs(np.asarray(F.schlick(cos, r0)) - exact))
        assert err_f82 < err_schlick
    # The Lazanyi correction a cos (1 - cos)^alpha, checked at one point by hand.
    got = float(F.lazanyi(np.float64(0.5), np.float64(0.2), np.float64(3.0), 0.7, 6.0))
    base = ((0.2 - 1) ** 2 + 4 * 0.2 * 0.5**5 + 9.0) / ((1.2) ** 2 + 9.0)
    assert got == pytest.approx(base - 0.7 * 0.5 * 0.5**6, abs=1e-15)


# --------------------------------------------------------------------------------------------
# Input validation


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: F.exact(0.5, 0.0), r"ior .*must be in \(0, 1e\+06\]; got 0"),
        (lambda: F.exact(0.5, -1.5), r"ior \(a refractive index\)"),
        (lambda: F.exact(0.5, 1.5, 0.0), r"ior_outside"),
        (lambda: F.exact(1.2, 1.5), r"cos_theta .*must be in \[0, 1\]; got 1.2"),
        (lambda: F.exact(np.array([0.5, -0.1]), 1.5), r"first at index \(1,\)"),
        (lambda: F.exact(np.nan, 1.5), r"cos_theta .*must be finite"),
        (lambda: F.exact(0.5, np.inf), r"ior .*must be finite"),
        (lambda: F.schlick(0.5, 1.5), r"r0 .*must be in \[0, 1\]"),
        (lambda: F.schlick(0.5, -0.01), r"r0"),
        (lambda: F.ior_from_r0(1.0), r"r0 .*must be in \[0, 1\); got 1"),
        (lambda: F.conductor(0.5, 0.2, -1.0), r"k \(extinction coefficient\)"),
        (lambda: F.conductor(0.5, 0.0, 1.0), r"ior"),
        (lambda: F.f82_tint(0.5, 0.9, -0.1), r"tint"),
        (lambda: F.lazanyi(0.5, 0.2, 3.0, a=-1.0), r"\ba\b"),
        (lambda: F.r0_from_ior(0.0), r"ior"),
        (lambda: F.critical_cos(-1.0), r"ior"),
    ],
)
def test_invalid_arguments_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_non_numeric_argument_is_a_type_error():
    with pytest.raises(TypeError, match="cos_theta must be a real number"):
        F.exact("0.5", 1.5)


def test_cosine_rounding_is_tolerated_and_clamped():
    # A dot product of unit float32 vectors can come out a few ulps past 1 or below 0.
    assert float(F.exact(np.float32(1 + 4e-7), 1.5)) == float(F.exact(1.0, 1.5))
    assert float(F.exact(np.float32(-4e-7), 1.5)) == 1.0


def test_traced_invalid_values_give_nan():
    # Under jit the checks cannot run: invalid IORs give NaN, cosines are clamped.
    assert np.isnan(jax.jit(F.exact)(0.5, -1.5))
    assert np.isnan(jax.jit(F.conductor)(0.5, 0.2, -3.0))
    assert np.isnan(jax.jit(F.ior_from_r0)(1.5))
    assert np.isnan(jax.jit(F.schlick)(0.5, 2.0))
    assert float(jax.jit(F.exact)(1.5, 1.5)) == pytest.approx(float(F.exact(1.0, 1.5)), rel=1e-6)


# --------------------------------------------------------------------------------------------
# Dtypes, broadcasting, transformations


FUNCS = {
    "exact": (F.exact, (1.5, 1.0)),
    "exact_sp": (lambda c, n, o: jnp.stack(F.exact_sp(c, n, o)), (1.5, 1.0)),
    "schlick": (F.schlick, (0.04,)),
    "schlick_ior": (F.schlick_ior, (1.0, 1.5)),
    "conductor": (F.conductor, (0.2, 3.0)),
    "f82_tint": (F.f82_tint, (0.9, 0.95)),
    "lazanyi": (F.lazanyi, (0.2, 3.0, 0.3, 6.0)),
}


@pytest.mark.parametrize("name", sorted(FUNCS))
@pytest.mark.parametrize("dtype", DTYPES)
def test_dtype_is_preserved(name, dtype):
    fn, params = FUNCS[name]
    out = fn(np.linspace(0, 1, 7, dtype=dtype), *(dtype(p) for p in params))
    assert out.dtype == dtype
    # Python scalars and integers never promote: float32 is the default.
    assert fn(0.5, *params).dtype == np.float32
    # ... and neither do the derivative rules.
    grads = jax.grad(lambda *a: jnp.sum(fn(*a)), argnums=tuple(range(1 + len(params))))(
        np.linspace(0, 1, 7, dtype=dtype), *(dtype(p) for p in params)
    )
    assert all(g.dtype == dtype for g in grads)


def test_broadcasting():
    cos = np.linspace(0, 1, 5)[:, None]
    ior = np.array([1.33, 1.5, 2.4])
    out = F.exact(cos, ior)
    assert out.shape == (5, 3)
    np.testing.assert_allclose(out[:, 1], F.exact(cos[:, 0], 1.5))
    assert F.conductor(cos, ior, np.array([[[1.0]], [[2.0]]])).shape == (2, 5, 3)


@pytest.mark.parametrize("name", sorted(FUNCS))
def test_jit_vmap_grad_agree_with_eager(name):
    fn, params = FUNCS[name]
    cos = jnp.linspace(0.0, 1.0, 33, dtype=jnp.float32)
    eager = fn(cos, *params)
    np.testing.assert_allclose(jax.jit(fn)(cos, *params), eager, rtol=2e-6, atol=1e-7)
    vm = jax.vmap(lambda c: fn(c, *params), out_axes=-1)(cos)
    np.testing.assert_allclose(vm, eager, rtol=2e-6, atol=1e-7)

    def scalar(c):
        return jnp.sum(fn(c, *params))

    g_grad = jax.vmap(jax.grad(scalar))(cos)
    g_jit = jax.jit(jax.vmap(jax.grad(scalar)))(cos)
    g_fwd = jax.vmap(jax.jacfwd(scalar))(cos)
    assert np.all(np.isfinite(g_grad))
    np.testing.assert_allclose(g_jit, g_grad, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g_fwd, g_grad, rtol=1e-5, atol=1e-6)


# Edge values of the closed domain named in the issue: cos exactly 0 and 1, relative IOR exactly
# 1, exactly at and on both sides of each critical angle.
_EDGE_COS = [0.0, 1.0, 1e-30, 0.5]
for _n in (1.33, 1.5, 2.4):
    _cc = math.sqrt(1 - 1 / _n**2)
    _EDGE_COS += [_cc, np.nextafter(_cc, 0), np.nextafter(_cc, 1), _cc - 1e-6, _cc + 1e-6]
_EDGE_IOR = [
    (1.0, 1.0),
    (1.5, 1.5),
    (1.5, 1.0),
    (1.0, 1.5),
    (1.33, 1.0),
    (1.0, 1.33),
    (2.4, 1.0),
    (1.0, 2.4),
    (1.0 + 1e-7, 1.0),
    (1.0, 1.0 + 1e-7),
]

_GRADS = {
    "exact": jax.jit(jax.grad(F.exact, argnums=(0, 1, 2))),
    "rs": jax.jit(jax.grad(lambda c, n, o: F.exact_sp(c, n, o)[0], argnums=(0, 1, 2))),
    "rp": jax.jit(jax.grad(lambda c, n, o: F.exact_sp(c, n, o)[1], argnums=(0, 1, 2))),
    "schlick_ior": jax.jit(jax.grad(F.schlick_ior, argnums=(0, 1, 2))),
    "conductor": jax.jit(jax.grad(F.conductor, argnums=(0, 1, 2, 3))),
}


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", ["exact", "rs", "rp", "schlick_ior"])
def test_gradients_finite_on_edges(name, dtype):
    grad = _GRADS[name]
    for c in _EDGE_COS:
        for n, o in _EDGE_IOR:
            g = grad(dtype(c), dtype(n), dtype(o))
            assert all(np.isfinite(x) for x in g), (name, c, n, o, g)


@pytest.mark.parametrize("dtype", DTYPES)
def test_other_gradients_finite_on_edges(dtype):
    for c in _EDGE_COS:
        for eta, k in ((1.0, 0.0), (0.5, 0.0), (1.5, 0.0), (0.2, 3.0), (1.0, 1e-20)):
            g = _GRADS["conductor"](dtype(c), dtype(eta), dtype(k), dtype(1.0))
            assert all(np.isfinite(x) for x in g), (c, eta, k, g)
        for r0 in (0.0, 0.04, 0.999, 1.0):
            g = jax.grad(F.schlick, argnums=(0, 1))(dtype(c), dtype(r0))
            assert all(np.isfinite(x) for x in g)
            g = jax.grad(F.f82_tint, argnums=(0, 1, 2))(dtype(c), dtype(r0), dtype(0.9))
            assert all(np.isfinite(x) for x in g)
        g = jax.grad(F.lazanyi, argnums=(0, 1, 2, 3, 4))(
            dtype(c), dtype(0.2), dtype(3.0), dtype(0.5), dtype(6.0)
        )
        assert all(np.isfinite(x) for x in g)
    for r0 in (0.0, 1e-30, 0.04, 0.99):
        assert np.isfinite(jax.grad(F.ior_from_r0)(dtype(r0)))
    for n in (1.0, 1.5, 0.5):
        assert np.all(np.isfinite(jax.grad(F.r0_from_ior, argnums=(0, 1))(dtype(n), dtype(1.0))))
        assert np.all(np.isfinite(jax.grad(F.critical_cos, argnums=(0, 1))(dtype(1.0), dtype(n))))


@pytest.mark.x64
def test_gradient_values_at_normal_incidence():
    # dR0/dn = 4 (n - 1) / (n + 1)^3 for R0 = ((n - 1)/(n + 1))^2, and dR/dcos = 0 at cos = 1
    # (R is even in theta).
    for n in (1.33, 1.5, 2.4):
        gc, gn, _ = _GRADS["exact"](np.float64(1.0), np.float64(n), np.float64(1.0))
        assert float(gn) == pytest.approx(4 * (n - 1) / (n + 1) ** 3, rel=1e-12)
        assert abs(float(gc)) < 1e-12


# --------------------------------------------------------------------------------------------
# Property tests

cosines = st.floats(0.0, 1.0)
iors = st.floats(0.1, 10.0)


@pytest.mark.x64
@given(cosines, iors, iors)
@example(1.0, 1.0, 7.915008881527603)  # normal incidence: rs = rp, float32 differs by 1.2e-6
def test_dielectric_reflectance_in_unit_interval(c, n, o):
    for dtype in (np.float32, np.float64):
        args = (dtype(c), dtype(n), dtype(o))
        r = float(F.exact(*args))
        rs, rp = (float(x) for x in F.exact_sp(*args))
        s = float(F.schlick_ior(*args))
        for v in (r, rs, rp, s):
            assert 0.0 <= v <= 1.0
        # p-polarized light is never reflected more than s-polarized.  The two are computed
        # along different paths, each to a few ulps; where they are equal (normal incidence)
        # float32 leaves them up to ~10 ulps apart: allow 32 ulps of the value.
        assert rp <= rs + 32 * np.finfo(dtype).eps * max(rs, 1e-30)


@given(cosines, st.floats(0.01, 10.0), st.floats(0.0, 10.0))
def test_conductor_reflectance_in_unit_interval(c, eta, k):
    r = float(F.conductor(np.float32(c), np.float32(eta), np.float32(k)))
    assert 0.0 <= r <= 1.0
    np.testing.assert_allclose(
        r, ref.conductor(np.float32(c), np.float32(eta), np.float32(k)), atol=5e-6
    )


@pytest.mark.x64
@given(cosines, iors, iors)
def test_gradients_finite_everywhere(c, n, o):
    for dtype in (np.float32, np.float64):
        for name in ("exact", "rs", "rp", "schlick_ior"):
            g = _GRADS[name](dtype(c), dtype(n), dtype(o))
            assert all(np.isfinite(x) for x in g), (name, g)


def _central_difference(fn, args, i, h):
    up = list(args)
    dn = list(args)
    up[i] = args[i] + h
    dn[i] = args[i] - h
    return (float(fn(*up)) - float(fn(*dn))) / (2 * h)


@pytest.mark.x64
@given(st.floats(0.02, 0.98), st.floats(0.3, 4.0), st.floats(0.3, 4.0))
def test_float64_gradients_match_finite_differences(c, n, o):
    ccos = math.sqrt(max(0.0, 1 - (n / o) ** 2))
    assume(abs(c - ccos) > 2e-3 and abs(n - o) > 1e-3)  # away from the kinks
    args = (np.float64(c), np.float64(n), np.float64(o))
    # Central differences with h = 1e-6: truncation ~h^2 * R''' and rounding ~eps / h ~ 1e-10,
    # both far below the 1e-6 (relative + absolute) tolerance for R' of order 1.
    for name, fn in (
        ("exact", F.exact),
        ("schlick_ior", F.schlick_ior),
        ("rp", lambda *a: F.exact_sp(*a)[1]),
    ):
        grad = _GRADS[name](*args)
        for i in range(3):
            fd = _central_difference(fn, args, i, 1e-6)
            assert float(grad[i]) == pytest.approx(fd, rel=1e-5, abs=1e-6), (name, i)


@pytest.mark.x64
@given(st.floats(0.02, 0.98), st.floats(0.05, 4.0), st.floats(1e-3, 8.0))
def test_conductor_float64_gradients_match_finite_differences(c, eta, k):
    args = (np.float64(c), np.float64(eta), np.float64(k), np.float64(1.0))
    grad = _GRADS["conductor"](*args)
    for i in range(3):
        fd = _central_difference(F.conductor, args, i, 1e-6)
        assert float(grad[i]) == pytest.approx(fd, rel=1e-5, abs=1e-6), i


@pytest.mark.x64
@given(st.floats(0.0, 0.95))
def test_ior_from_r0_inverts_r0_from_ior(r0):
    n = F.ior_from_r0(np.float64(r0))
    assert float(F.r0_from_ior(n)) == pytest.approx(r0, abs=1e-12)
    assert float(n) >= 1.0


def test_extreme_iors_and_mismatched_shapes_are_refused():
    # Beyond 1e6 the formulas' intermediate terms leave float32's range (exact(0, 1e19) gave
    # 0.5, exact(0.5, 1, 1e20) and conductor(0.5, 1e10, 0) NaN); at 1e6 they are still right.
    for call in (
        lambda: F.exact(0.0, 1e19),
        lambda: F.exact(0.5, 1.0, 1e20),
        lambda: F.conductor(0.5, 1e10, 0.0),
        lambda: F.conductor(0.5, 0.2, 1e10),
    ):
        with pytest.raises(ValueError, match=r"must be in \(0, 1e\+06\]|must be in \[0, 1e\+06\]"):
            call()
    assert float(F.exact(0.0, 1e6)) == 1.0
    assert float(F.exact(0.5, 1.0, 1e6)) == 1.0  # total internal reflection
    assert 0.99 < float(F.conductor(0.5, 1e6, 1e6)) <= 1.0
    # Shapes that do not broadcast are named, instead of a bare error from inside a formula.
    with pytest.raises(ValueError, match=r"cos_theta, ior, ior_outside must broadcast together"):
        F.exact(np.array([0.5, 0.2]), np.array([1.5, 1.3, 1.2]))
    with pytest.raises(ValueError, match=r"cos_theta, r0 must broadcast together"):
        F.schlick(np.array([0.5, 0.2]), np.array([0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match=r"cos_theta, ior, k, ior_outside must broadcast"):
        F.conductor(np.array([0.5, 0.2]), np.array([1.5, 1.3, 1.2]), 3.0)
