"""The Fresnel formulas as functions of arrays (the conventions: :mod:`fresnelfit.fresnel`)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._numerics import as_float, elementwise_partials, float_dtype, safe_div, safe_sqrt
from .._validate import check_range

__all__ = [
    "F82_COS",
    "MAX_IOR",
    "brewster_cos",
    "conductor",
    "critical_cos",
    "diffuse_reflectance",
    "exact",
    "exact_sp",
    "f82_tint",
    "f82_tint_from_conductor",
    "ior_from_r0",
    "lazanyi",
    "r0_from_ior",
    "schlick",
    "schlick_ior",
]

#: The cosine at which Hoffman's F82-tint model is pinned: 1/7, an angle of about 81.8 degrees.
F82_COS = 1.0 / 7.0

_COS_MEANING = "cosine of the angle of incidence"


def _cos_tol(dtype) -> float:
    # A cosine computed as the dot product of two normalized float32 vectors can come out a few
    # ulps outside [0, 1]; 8 ulps (about 1e-6 in float32) is accepted and clamped.
    return 8.0 * float(jnp.finfo(dtype).eps)


def _clamp01(x: Array) -> Array:
    # where (not jnp.clip): jnp.clip's gradient is halved exactly at the bounds, where's is not.
    return jnp.where(x < 0, jnp.zeros_like(x), jnp.where(x > 1, jnp.ones_like(x), x))


def _cos_input(cos_theta, dtype) -> Array:
    # Checked here, clamped inside the differentiated cores (one fused loop with the rest).
    check_range(cos_theta, "cos_theta", lo=0.0, hi=1.0, tol=_cos_tol(dtype), meaning=_COS_MEANING)
    return as_float(cos_theta, dtype)


#: The largest refractive index (or extinction coefficient) accepted: beyond it the formulas'
#: intermediate terms (eta^2, 1 / eta^2, (eta^2 - k^2)^2) leave float32's range.
MAX_IOR = 1e6


def _ior_input(ior, name: str, dtype) -> Array:
    check_range(ior, name, lo=0.0, lo_open=True, hi=MAX_IOR, meaning="a refractive index")
    return as_float(ior, dtype)


def _common_dtype(**arrays):
    """The arguments' common float dtype, after checking that their shapes broadcast (a
    ``ValueError`` naming them, rather than a bare error from inside the formulas)."""
    shapes = {name: tuple(np.shape(x)) for name, x in arrays.items()}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        got = ", ".join(f"{n} {list(sh)}" for n, sh in shapes.items())
        raise ValueError(f"{', '.join(shapes)} must broadcast together; got shapes {got}") from None
    return float_dtype(*arrays.values())


def _nan_unless(valid: Array, x: Array) -> Array:
    return jnp.where(valid, x, jnp.nan)


def _dielectric_inputs(cos_theta, ior, ior_outside) -> tuple[Array, Array, Array]:
    """``(cos_theta, ior, ior_outside)`` checked (when concrete) and converted to one dtype."""
    dtype = _common_dtype(cos_theta=cos_theta, ior=ior, ior_outside=ior_outside)
    return (
        _cos_input(cos_theta, dtype),
        _ior_input(ior, "ior", dtype),
        _ior_input(ior_outside, "ior_outside", dtype),
    )


def _dielectric_terms(cos_theta: Array, nt: Array, ni: Array):
    """The shared intermediate quantities of the exact dielectric formulas.

    Returns ``(cos_in, cos, eta, c, g, tir, same, valid)``: ``cos_in`` the clamped input,
    ``eta = n_i / n_t``, ``tir`` the totally reflecting entries, ``same`` those with relative
    IOR exactly 1 and ``valid`` those with positive IORs; on ``tir | same`` entries ``cos`` is
    replaced by 1, elsewhere it is ``cos_in``; ``c = eta cos`` and ``g`` is the transmitted
    cosine.
    """
    cos_in = _clamp01(cos_theta)
    valid = (nt > 0) & (ni > 0)
    eta = ni / jnp.where(valid, nt, 1)
    # g^2 = 1 - eta^2 sin^2(theta), written so that it has no cancellation at eta = 1.
    g2 = (1 - eta) * (1 + eta) + (eta * cos_in) ** 2
    tir = g2 <= 0
    same = eta == 1
    # Double where: the formulas are singular (0/0 at grazing for eta = 1) or irrelevant (total
    # internal reflection) on these entries, so they are evaluated at normal incidence instead
    # and the result is replaced by the known value.  Their gradients are then exactly zero.
    cos = jnp.where(tir | same, jnp.ones_like(cos_in), cos_in)
    c = eta * cos
    g = safe_sqrt(jnp.where(tir | same, (1 - eta) * (1 + eta) + c * c, g2))
    return cos_in, cos, eta, c, g, tir, same, valid


@elementwise_partials
def _exact(cos_theta: Array, nt: Array, ni: Array) -> Array:
    _, _, eta, c, g, tir, same, valid = _dielectric_terms(cos_theta, nt, ni)
    eta2 = eta * eta
    gpc, gmc = g + c, g - c
    a = safe_div(gmc, gpc, 1.0)
    # c (g - c) + eta^2 = eta (cos_i cos_t + eta sin_i^2) > 0 for eta > 0.
    b = safe_div(c * gpc - eta2, c * gmc + eta2)
    r = 0.5 * a * a * (1 + b * b)
    r = jnp.where(r > 1, jnp.ones_like(r), r)  # |a|, |b| <= 1; absorb the last-ulp overshoot
    r = jnp.where(tir, jnp.ones_like(r), r)
    r = jnp.where(same, jnp.zeros_like(r), r)
    return _nan_unless(valid, r)


def exact(
    cos_theta: Float[ArrayLike, "*#batch"],
    ior: Float[ArrayLike, "*#batch"],
    ior_outside: Float[ArrayLike, "*#batch"] = 1.0,
) -> Float[Array, "*batch"]:
    r"""Exact unpolarized reflectance of a smooth dielectric interface.

    The form of the reference lecture (Cook and Torrance 1982):

    $$R = \tfrac12 \left(\frac{g-c}{g+c}\right)^2
          \left(1 + \left(\frac{c(g+c) - \eta^2}{c(g-c) + \eta^2}\right)^2\right),\quad
      c = \eta\cos\theta,\quad g = \sqrt{1 + c^2 - \eta^2},\quad \eta = n_i / n_t,$$

    with ``n_i = ior_outside`` and ``n_t = ior``.  ``g`` is the cosine of the transmitted angle;
    where ``g^2 < 0`` the light is totally internally reflected and ``R = 1`` exactly.  For a
    relative IOR of exactly 1 the result is 0 everywhere (grazing included).

    **Arguments:** ``cos_theta`` in [0, 1]; ``ior`` > 0; ``ior_outside`` > 0 (default 1).
    All broadcast together.

    **Returns:** the reflectance, in [0, 1], with the broadcast shape.
    """
    return _exact(*_dielectric_inputs(cos_theta, ior, ior_outside))


@elementwise_partials
def _exact_sp(cos_theta: Array, nt: Array, ni: Array) -> tuple[Array, Array]:
    _, cos, eta, c, g, tir, same, valid = _dielectric_terms(cos_theta, nt, ni)
    rs = safe_div(c - g, c + g, 1.0) ** 2
    rp = safe_div(cos - eta * g, cos + eta * g, 1.0) ** 2
    one, zero = jnp.ones_like(rs), jnp.zeros_like(rs)
    rs = jnp.where(same, zero, jnp.where(tir, one, rs))
    rp = jnp.where(same, zero, jnp.where(tir, one, rp))
    return _nan_unless(valid, rs), _nan_unless(valid, rp)


def exact_sp(
    cos_theta: Float[ArrayLike, "*#batch"],
    ior: Float[ArrayLike, "*#batch"],
    ior_outside: Float[ArrayLike, "*#batch"] = 1.0,
) -> tuple[Float[Array, "*batch"], Float[Array, "*batch"]]:
    r"""Exact s- and p-polarized reflectances ``(rs, rp)`` of a smooth dielectric interface.

    From the amplitude (Fresnel) equations with ``cos_t = g`` as in :func:`exact`:
    ``rs = ((n_i cos_i - n_t cos_t) / (n_i cos_i + n_t cos_t))^2`` and
    ``rp = ((n_t cos_i - n_i cos_t) / (n_t cos_i + n_i cos_t))^2``.  ``(rs + rp) / 2`` equals
    :func:`exact`; ``rp`` vanishes at Brewster's angle; both are 1 under total internal
    reflection and 0 for a relative IOR of exactly 1.  Arguments as for :func:`exact`.
    """
    return _exact_sp(*_dielectric_inputs(cos_theta, ior, ior_outside))


def critical_cos(
    ior: Float[ArrayLike, "*#batch"], ior_outside: Float[ArrayLike, "*#batch"] = 1.0
) -> Float[Array, "*batch"]:
    """Cosine of the critical angle ``sqrt(1 - (n_t/n_i)^2)``; 0 where there is none (n_t >= n_i).

    Light arriving with ``cos_theta`` below this value is totally internally reflected.
    """
    dtype = _common_dtype(ior=ior, ior_outside=ior_outside)
    nt = _ior_input(ior, "ior", dtype)
    ni = _ior_input(ior_outside, "ior_outside", dtype)
    valid = (nt > 0) & (ni > 0)
    rel = nt / jnp.where(valid, ni, 1)
    return _nan_unless(valid, safe_sqrt((1 - rel) * (1 + rel)))


def brewster_cos(
    ior: Float[ArrayLike, "*#batch"], ior_outside: Float[ArrayLike, "*#batch"] = 1.0
) -> Float[Array, "*batch"]:
    """Cosine of Brewster's angle ``atan(n_t / n_i)``, where ``rp`` vanishes."""
    dtype = _common_dtype(ior=ior, ior_outside=ior_outside)
    nt = _ior_input(ior, "ior", dtype)
    ni = _ior_input(ior_outside, "ior_outside", dtype)
    valid = (nt > 0) & (ni > 0)
    # cos(atan(x)) = 1 / sqrt(1 + x^2) = n_i / sqrt(n_i^2 + n_t^2)
    return _nan_unless(valid, ni / jnp.sqrt(ni * ni + nt * nt))


def schlick(
    cos_theta: Float[ArrayLike, "*#batch"], r0: Float[ArrayLike, "*#batch"]
) -> Float[Array, "*batch"]:
    r"""Schlick's approximation ``R0 + (1 - R0)(1 - cos)^5`` (Schlick 1994).

    Schlick, C. "An Inexpensive BRDF Model for Physically-based Rendering." Computer Graphics
    Forum 13(3), 1994.  ``r0`` is the reflectance at normal incidence, in [0, 1]
    (:func:`r0_from_ior`); it is the same on both sides of an interface, so plain Schlick misses
    total internal reflection entirely (see :func:`schlick_ior` for the fix).
    """
    dtype = _common_dtype(cos_theta=cos_theta, r0=r0)
    cos = _clamp01(_cos_input(cos_theta, dtype))
    check_range(r0, "r0", lo=0.0, hi=1.0, meaning="reflectance at normal incidence")
    f0 = as_float(r0, dtype)
    m = 1 - cos
    return _nan_unless((f0 >= 0) & (f0 <= 1), f0 + (1 - f0) * m**5)


@elementwise_partials
def _schlick_ior(cos_theta: Array, nt: Array, ni: Array) -> Array:
    cos, _, eta, _, g, tir, _, valid = _dielectric_terms(cos_theta, nt, ni)
    f0 = ((1 - eta) / (1 + eta)) ** 2  # = ((n_t - n_i) / (n_t + n_i))^2
    cos_eff = jnp.where(eta > 1, g, cos)
    r = f0 + (1 - f0) * (1 - cos_eff) ** 5
    r = jnp.where(tir, jnp.ones_like(r), r)
    return _nan_unless(valid, r)


def schlick_ior(
    cos_theta: Float[ArrayLike, "*#batch"],
    ior: Float[ArrayLike, "*#batch"],
    ior_outside: Float[ArrayLike, "*#batch"] = 1.0,
) -> Float[Array, "*batch"]:
    r"""Schlick's approximation made right on both sides of the interface.

    De Greve, B. "Reflections and Refractions in Ray Tracing." 2006, section 5: when the light
    leaves the denser medium (``ior < ior_outside``) Schlick's polynomial is evaluated with the
    cosine of the *transmitted* angle, ``cos_t = sqrt(1 - (n_i/n_t)^2 sin^2)``, because Fresnel
    reflectance is symmetric under exchanging the incident and transmitted rays; beyond the
    critical angle the result is exactly 1.  Entering a denser medium it is plain
    :func:`schlick` with ``r0 = r0_from_ior(ior, ior_outside)``.  Arguments as for
    :func:`exact`.
    """
    return _schlick_ior(*_dielectric_inputs(cos_theta, ior, ior_outside))


def r0_from_ior(
    ior: Float[ArrayLike, "*#batch"], ior_outside: Float[ArrayLike, "*#batch"] = 1.0
) -> Float[Array, "*batch"]:
    """Reflectance at normal incidence ``((n_t - n_i) / (n_t + n_i))^2``, e.g. 0.04 for glass."""
    dtype = _common_dtype(ior=ior, ior_outside=ior_outside)
    nt = _ior_input(ior, "ior", dtype)
    ni = _ior_input(ior_outside, "ior_outside", dtype)
    valid = (nt > 0) & (ni > 0)
    return _nan_unless(valid, safe_div(nt - ni, nt + ni) ** 2)


def ior_from_r0(
    r0: Float[ArrayLike, "*#batch"], ior_outside: Float[ArrayLike, "*#batch"] = 1.0
) -> Float[Array, "*batch"]:
    r"""The IOR above ``ior_outside`` whose normal-incidence reflectance is ``r0``.

    Inverts :func:`r0_from_ior` on its branch ``ior >= ior_outside``:
    ``ior = n_i (1 + sqrt(R0)) / (1 - sqrt(R0))``.  ``r0`` must be in [0, 1) (``r0 -> 1`` is
    an infinite IOR).  The derivative ``d ior / d r0`` is infinite at ``r0 = 0``; there the
    returned gradient is large but finite (the slope of the square root at the smallest normal
    float).  (The other root, below ``ior_outside``, is ``ior_outside**2 / ior``.)
    """
    dtype = _common_dtype(r0=r0, ior_outside=ior_outside)
    check_range(r0, "r0", lo=0.0, hi=1.0, hi_open=True, meaning="reflectance at normal incidence")
    f0 = as_float(r0, dtype)
    ni = _ior_input(ior_outside, "ior_outside", dtype)
    valid = (f0 >= 0) & (f0 < 1) & (ni > 0)
    s = safe_sqrt(jnp.where(valid, f0, 0))
    return _nan_unless(valid, ni * (1 + s) / (1 - s))


def conductor(
    cos_theta: Float[ArrayLike, "*#batch"],
    ior: Float[ArrayLike, "*#batch"],
    k: Float[ArrayLike, "*#batch"],
    ior_outside: Float[ArrayLike, "*#batch"] = 1.0,
) -> Float[Array, "*batch"]:
    r"""Exact unpolarized reflectance of a conductor with complex IOR ``ior + i k``.

    The closed form for a complex relative index ``n = (ior + i k) / ior_outside`` (e.g.
    Lazányi and Szirmay-Kalos 2005, eqs. 3-4): with ``s^2 = 1 - cos^2``,
    ``a^2 + b^2 = sqrt((n^2 - k^2 - s^2)^2 + 4 n^2 k^2)`` and
    ``a = sqrt((a^2 + b^2 + n^2 - k^2 - s^2) / 2)`` (``n``, ``k`` relative to ``ior_outside``),

    $$R_s = \frac{a^2+b^2 - 2a\cos + \cos^2}{a^2+b^2 + 2a\cos + \cos^2},\quad
      R_p = R_s \frac{\cos^2(a^2+b^2) - 2a\cos s^2 + s^4}{\cos^2(a^2+b^2) + 2a\cos s^2 + s^4},$$

    and ``R = (R_s + R_p) / 2``.  At normal incidence it is
    ``((n - 1)^2 + k^2) / ((n + 1)^2 + k^2)``; with ``k = 0`` it equals :func:`exact` with
    the same ``ior``.

    **Arguments:** ``cos_theta`` in [0, 1]; ``ior`` > 0, the real part of the metal's
    (absolute) refractive index; ``k`` >= 0 (the extinction
    coefficient); ``ior_outside`` > 0, the (real) IOR of the medium the light comes from.
    """
    dtype = _common_dtype(cos_theta=cos_theta, ior=ior, k=k, ior_outside=ior_outside)
    cos = _cos_input(cos_theta, dtype)
    n = _ior_input(ior, "ior", dtype)
    check_range(k, "k", lo=0.0, hi=MAX_IOR, meaning="extinction coefficient")
    kk = as_float(k, dtype)
    ni = _ior_input(ior_outside, "ior_outside", dtype)
    return _conductor(cos, n, kk, ni)


@elementwise_partials
def _conductor(cos: Array, n: Array, kk: Array, ni: Array) -> Array:
    cos = _clamp01(cos)
    valid = (n > 0) & (kk >= 0) & (ni > 0)
    inv = 1 / jnp.where(valid, ni, 1)
    n, kk = n * inv, kk * inv
    # The vacuum-like medium n = 1 + 0i reflects nothing and makes the formulas 0/0 at grazing:
    # evaluate those entries at normal incidence (double where) and return 0 for them below.
    vacuum = (n == 1) & (kk == 0)
    cos = jnp.where(vacuum, jnp.ones_like(cos), cos)
    c2 = cos * cos
    s2 = 1 - c2
    t0 = n * n - kk * kk - s2
    nk = n * kk
    a2b2 = safe_sqrt(t0 * t0 + 4 * nk * nk)
    # a^2 = (a2b2 + t0) / 2 cancels catastrophically when t0 < 0; there use a^2 b^2 = (n k)^2
    # with the stable b^2 = (a2b2 - t0) / 2 instead.
    p = 0.5 * (a2b2 + jnp.abs(t0))
    a = safe_sqrt(jnp.where(t0 >= 0, p, safe_div(nk * nk, p)))
    t1, t2 = a2b2 + c2, 2 * a * cos
    rs = safe_div(t1 - t2, t1 + t2)
    t3, t4 = c2 * a2b2 + s2 * s2, t2 * s2
    rp = rs * safe_div(t3 - t4, t3 + t4)
    r = 0.5 * (rs + rp)
    r = jnp.where(vacuum, jnp.zeros_like(r), jnp.where(r > 1, jnp.ones_like(r), r))
    return _nan_unless(valid, r)


def f82_tint(
    cos_theta: Float[ArrayLike, "*#batch"],
    r0: Float[ArrayLike, "*#batch"],
    tint: Float[ArrayLike, "*#batch"],
) -> Float[Array, "*batch"]:
    r"""Hoffman's F82-tint model for conductors: Schlick with a grazing-angle dip.

    Hoffman, N. "Generalization of Adobe's Fresnel Model." 2023 (the conductor Fresnel of
    OpenPBR and Adobe Standard Material), building on the form of Lazányi and Szirmay-Kalos
    (2005):

    $$F(\mu) = R_0 + (1 - R_0)(1 - \mu)^5 - a\,\mu(1 - \mu)^6,\quad
      a = \frac{S(\bar\mu)(1 - t)}{\bar\mu (1 - \bar\mu)^6},\quad \bar\mu = 1/7,$$

    where ``S`` is Schlick's polynomial and ``t = tint`` the ratio of the reflectance at
    ``cos = 1/7`` (about 82 degrees) to Schlick's value there; ``tint = 1`` is plain Schlick.
    :func:`f82_tint_from_conductor` picks ``(r0, tint)`` that make the model exact at normal
    incidence and at 82 degrees for a given complex IOR.

    **Arguments:** ``cos_theta`` in [0, 1]; ``r0`` in [0, 1]; ``tint`` >= 0 (values above 1
    raise the curve; physical metals have tint <= 1 in most of the visible range).
    """
    dtype = _common_dtype(cos_theta=cos_theta, r0=r0, tint=tint)
    cos = _clamp01(_cos_input(cos_theta, dtype))
    check_range(r0, "r0", lo=0.0, hi=1.0, meaning="reflectance at normal incidence")
    check_range(tint, "tint", lo=0.0, meaning="F82 tint")
    f0, t = as_float(r0, dtype), as_float(tint, dtype)
    mb = 1 - F82_COS
    s_bar = f0 + (1 - f0) * mb**5
    a = s_bar * (1 - t) / (F82_COS * mb**6)
    m = 1 - cos
    r = f0 + (1 - f0) * m**5 - a * cos * m**6
    return _nan_unless((f0 >= 0) & (f0 <= 1) & (t >= 0), r)


def f82_tint_from_conductor(
    ior: Float[ArrayLike, "*#batch"],
    k: Float[ArrayLike, "*#batch"],
    ior_outside: Float[ArrayLike, "*#batch"] = 1.0,
) -> tuple[Float[Array, "*batch"], Float[Array, "*batch"]]:
    """``(r0, tint)`` for :func:`f82_tint` matching :func:`conductor` at 0 and ~82 degrees."""
    dtype = _common_dtype(ior=ior, k=k, ior_outside=ior_outside)
    one = jnp.ones((), dtype)
    r0 = conductor(one, ior, k, ior_outside)
    r82 = conductor(jnp.asarray(F82_COS, dtype), ior, k, ior_outside)
    s82 = r0 + (1 - r0) * (1 - F82_COS) ** 5
    return r0, r82 / s82


def lazanyi(
    cos_theta: Float[ArrayLike, "*#batch"],
    ior: Float[ArrayLike, "*#batch"],
    k: Float[ArrayLike, "*#batch"],
    a: Float[ArrayLike, "*#batch"] = 0.0,
    alpha: Float[ArrayLike, "*#batch"] = 6.0,
) -> Float[Array, "*batch"]:
    r"""The Lazányi-Szirmay-Kalos Schlick-type approximation for metals.

    Lazányi, I. and Szirmay-Kalos, L. "Fresnel Term Approximations for Metals." WSCG 2005:

    $$F(\theta) \approx \frac{(n - 1)^2 + 4n(1 - \cos\theta)^5 + k^2}{(n + 1)^2 + k^2}
       - a \cos\theta (1 - \cos\theta)^\alpha,$$

    exact at normal incidence and at grazing; ``a`` (>= 0) is fitted per material to pull the
    curve down near grazing, with ``alpha`` around 6 (the value :func:`f82_tint` fixes).  With
    ``a = 0`` this is Schlick's polynomial with ``R0`` of the complex IOR.  ``ior + i k`` is
    the metal's IOR relative to vacuum (``n = ior`` above).
    """
    dtype = _common_dtype(cos_theta=cos_theta, ior=ior, k=k, a=a, alpha=alpha)
    cos = _clamp01(_cos_input(cos_theta, dtype))
    n = _ior_input(ior, "ior", dtype)
    check_range(k, "k", lo=0.0, hi=MAX_IOR, meaning="extinction coefficient")
    check_range(a, "a", lo=0.0, meaning="grazing correction weight")
    check_range(alpha, "alpha", lo=0.0, lo_open=True, meaning="grazing correction exponent")
    kk, aa, al = as_float(k, dtype), as_float(a, dtype), as_float(alpha, dtype)
    m = 1 - cos
    k2 = kk * kk
    base = ((n - 1) ** 2 + 4 * n * m**5 + k2) / ((n + 1) ** 2 + k2)
    # m ** alpha with a real exponent: m is 0 at normal incidence, where m ** alpha has an
    # infinite log-derivative in alpha; sanitise m before the power.
    safe_m = jnp.where(m > 0, m, 1)
    pw = jnp.where(m > 0, safe_m**al, jnp.zeros_like(m))
    valid = (n > 0) & (kk >= 0) & (aa >= 0) & (al > 0)
    return _nan_unless(valid, base - aa * cos * pw)


def diffuse_reflectance(eta: Float[ArrayLike, "*#batch"]) -> Float[Array, "*batch"]:
    r"""Mitsuba 3's fit of the diffuse Fresnel reflectance ``F_dr(eta) = 2 int_0^1 F(mu; eta) mu
    dmu`` (``fresnel_diffuse_reflectance`` in Mitsuba's ``fresnel.h``), ``eta`` the relative IOR.

    For ``eta < 1`` the fit of Egan and Hilgeman (1973),
    ``-1.4399 eta^2 + 0.7099 eta + 0.6681 + 0.0636 / eta``; otherwise that of d'Eon and Irving
    (2011), a quintic in ``x = 1 / eta``:
    ``0.919317 - 3.4793 x + 6.75335 x^2 - 7.80989 x^3 + 4.98554 x^4 - 1.36881 x^5``.
    ``diffuse_reflectance(1 / 1.5) = 0.596811`` (quadrature, by mpmath: 0.596346): this is
    the internal reflectance Mitsuba's ``plastic`` uses, reproduced so that fresnelfit agrees
    with it.  Differentiable in ``eta`` (> 0).
    """
    check_range(eta, "eta", lo=0.0, lo_open=True, meaning="a relative refractive index")
    e = as_float(eta, float_dtype(eta))
    safe = jnp.where(e > 0, e, 1)
    x = 1 / safe
    approx_1 = 0.0636 * x + (safe * (safe * -1.4399 + 0.7099) + 0.6681)
    approx_2 = 0.919317 + x * (
        -3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 + x * -1.36881)))
    )
    return jnp.where(e > 0, jnp.where(e < 1, approx_1, approx_2), jnp.nan)
