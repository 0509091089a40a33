r"""Per-pixel shading: reflection geometry, Fresnel models, materials and environment shaders.

Everything here is pure and per pixel: a shader maps unit ``normal`` and ``view`` arrays
``[..., 3]`` to outgoing radiance ``[..., C]``.  This module knows nothing about rasterization
(it imports neither :mod:`fresnelfit.raster` nor :mod:`fresnelfit.render`).

**Vector conventions.**  All vectors are world-space ``[..., 3]``.  ``n`` is the unit surface
normal, ``v`` the unit direction *from the surface toward the eye*.  The mirror direction
``r = reflect(v, n) = 2 (n . v) n - v`` points from the surface toward the environment, the
direction whose radiance a mirror shows.  The cosine used for Fresnel terms is
``cos = clamp(n . v, 0, 1)``: a back-facing pixel (``n . v < 0``) is shaded as grazing
(``cos = 0``), where every Fresnel model gives ``F = 1``.

**Inputs.**  As in :meth:`fresnelfit.envmap.AbstractEnvMap.sample`, non-unit normals and views
are normalized; zero, NaN or infinite vectors raise ``ValueError`` when concrete (under ``jit``
a zero vector gives a zero direction and NaN gives NaN).

**Units.**  Environment radiance ``L`` is in the map's units (e.g. W sr^-1 m^-2, or just linear
RGB); irradiance ``E = int L cos`` is in those units times steradians; reflectances ``kd``,
``ks`` and ``F`` are dimensionless; shaders return radiance in the map's units.

**Gradients.**  Every float of a :class:`Material` or Fresnel model is a pytree leaf, so
``jax.grad``/``eqx.filter_grad`` differentiate through them and changing a value does not
recompile a jitted function that takes the shader as an argument.  An :class:`Environment`
precomputes its SH coefficients (and, with ``specular="chain"``, its prefiltered chain) when
it is built; to differentiate with respect to the map's texels through those, build the
:class:`Environment` inside the differentiated function.  :meth:`Environment.radiance`, the
``"brute"`` irradiance and the ``"exact"`` specular lookups read the map directly and are
differentiable in its texels as stored.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import fresnel as _fr
from . import prefilter, sh
from ._numerics import as_float, float_dtype, safe_sqrt
from ._validate import check_directions, check_range
from .envmap import AbstractEnvMap

__all__ = [
    "AbstractFresnel",
    "AbstractShader",
    "Coated",
    "Conductor",
    "ConstantFresnel",
    "Dielectric",
    "Environment",
    "F82Tint",
    "Material",
    "Plastic",
    "Schlick",
    "SchlickTransmitted",
    "ShadingBuffers",
    "fresnel_diffuse_reflectance",
    "reflect",
    "refract",
]


# ---- vectors ------------------------------------------------------------------------------


def _unit(x, name: str) -> Array:
    """``x / |x|`` after checking (when concrete) that ``x`` is ``[..., 3]``, finite, non-zero.

    Finite gradients at ``x = 0`` (the result is 0 there; only reachable under a trace)."""
    check_directions(x, name)
    a = as_float(x, float_dtype(x))
    n2 = jnp.sum(a * a, axis=-1, keepdims=True)
    ok = n2 > 0
    return jnp.where(ok, a * jax.lax.rsqrt(jnp.where(ok, n2, 1)), 0)


def _dot(a: Array, b: Array) -> Array:
    return jnp.sum(a * b, axis=-1)


def _clamp01(x: Array) -> Array:
    # where (not clip): full gradient at the bounds, as in fresnelfit.fresnel.
    return jnp.where(x < 0, jnp.zeros_like(x), jnp.where(x > 1, jnp.ones_like(x), x))


def _same_dtype(*xs):
    dtype = float_dtype(*xs)
    return tuple(x.astype(dtype) for x in xs)


def reflect(
    v: Float[ArrayLike, "*#batch 3"], n: Float[ArrayLike, "*#batch 3"]
) -> Float[Array, "*batch 3"]:
    """The mirror direction ``r = 2 (n . v) n - v`` (unit; ``v``, ``n`` broadcast).

    ``v`` points from the surface toward the eye, ``n`` is the surface normal; ``r`` points
    from the surface toward the environment and makes the same angle with ``n`` as ``v``.
    Both inputs are normalized (zero/NaN vectors raise ``ValueError`` when concrete).
    """
    v, n = _same_dtype(_unit(v, "v"), _unit(n, "n"))
    return 2 * _dot(n, v)[..., None] * n - v


def refract(
    v: Float[ArrayLike, "*#batch 3"],
    n: Float[ArrayLike, "*#batch 3"],
    eta: Float[ArrayLike, "*#batch"],
) -> tuple[Float[Array, "*batch 3"], Bool[Array, "*batch"]]:
    r"""The refracted direction by Snell's law and a total-internal-reflection flag.

    ``v`` points from the surface toward the eye (the light travels along ``-v``), ``n`` is the
    normal on the eye's side (``n . v >= 0``; for a back-facing configuration flip ``n`` and
    invert ``eta``, as for :mod:`fresnelfit.fresnel`).  ``eta = n_t / n_i`` is the *relative*
    refractive index of the medium behind the surface with respect to the eye's side (the
    ``ior / ior_outside`` of :mod:`fresnelfit.fresnel`; 1.5 for air to glass), so that
    ``sin(theta_v) / sin(theta_t) = eta``.  With ``c = n . v`` and
    ``cos_t = sqrt(1 - (1 - c^2) / eta^2)``:

    $$t = -v / \eta + (c / \eta - \cos_t)\, n,$$

    a unit vector pointing away from the eye's side (``n . t = -cos_t``).  Where
    ``sin(theta_t) = sin(theta_v) / eta > 1`` no light is transmitted: the flag is ``True`` and
    the returned direction is the mirror direction :func:`reflect` ``(v, n)``, where all the
    light goes.  Gradients are finite everywhere (the square root is sanitised before it is
    evaluated).

    **Returns:** ``(t, tir)``, ``t`` ``[..., 3]`` and the boolean ``tir`` ``[...]``.
    """
    check_range(eta, "eta", lo=0.0, lo_open=True, meaning="a relative refractive index")
    v, n = _same_dtype(_unit(v, "v"), _unit(n, "n"))
    e = as_float(eta, float_dtype(eta, v))
    v, n = v.astype(e.dtype), n.astype(e.dtype)
    c = _dot(n, v)
    inv = 1 / e
    # 1 - sin_t^2 = 1 - (1 - c^2) / eta^2, with no cancellation near eta = 1.
    k = (1 - inv) * (1 + inv) + (inv * c) ** 2
    tir = k < 0
    cos_t = safe_sqrt(jnp.where(tir, jnp.ones_like(k), k))
    t = -inv[..., None] * v + (inv * c - cos_t)[..., None] * n
    r = 2 * c[..., None] * n - v
    return jnp.where(tir[..., None], r, t), tir


# ---- Fresnel models -----------------------------------------------------------------------


def _leaf(x, name: str, **check) -> Array:
    """A float parameter as a JAX array leaf (float32 unless given float64 under x64)."""
    check_range(x, name, **check)
    return as_float(x, float_dtype(x))


class AbstractFresnel(eqx.Module):
    """A Fresnel reflectance model: ``F(cos)`` for cosines in [0, 1] (broadcasting).

    Parameters are array leaves (scalars or per channel, e.g. ``[3]``); ``F(cos[..., None])``
    then gives ``[..., C]``.  Cosines are those of :mod:`fresnelfit.fresnel`.
    """

    def __call__(self, cos_theta: Float[ArrayLike, "*#batch"]) -> Float[Array, "*batch"]:
        raise NotImplementedError


class Dielectric(AbstractFresnel):
    """The exact dielectric reflectance :func:`fresnelfit.fresnel.exact` ``(cos, ior,
    ior_outside)``: ``ior`` is the IOR of the material, ``ior_outside`` that of the medium the
    eye is in (default 1)."""

    ior: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, ior: Float[ArrayLike, "*#c"], ior_outside: Float[ArrayLike, "*#c"] = 1.0):
        self.ior = _leaf(ior, "ior", lo=0.0, lo_open=True, meaning="a refractive index")
        self.ior_outside = _leaf(
            ior_outside, "ior_outside", lo=0.0, lo_open=True, meaning="a refractive index"
        )

    @property
    def eta(self) -> Array:
        """The relative IOR ``ior / ior_outside``."""
        return self.ior / self.ior_outside

    def __call__(self, cos_theta):
        return _fr.exact(cos_theta, self.ior, self.ior_outside)


class Schlick(AbstractFresnel):
    """Schlick's approximation :func:`fresnelfit.fresnel.schlick` ``(cos, r0)``."""

    r0: Float[Array, "*#c"]

    def __init__(self, r0: Float[ArrayLike, "*#c"]):
        self.r0 = _leaf(r0, "r0", lo=0.0, hi=1.0, meaning="reflectance at normal incidence")

    @classmethod
    def from_ior(cls, ior, ior_outside=1.0) -> Schlick:
        """Schlick with ``r0 = fresnel.r0_from_ior(ior, ior_outside)`` (differentiable in the
        IORs when called under a trace)."""
        return cls(_fr.r0_from_ior(ior, ior_outside))

    def __call__(self, cos_theta):
        return _fr.schlick(cos_theta, self.r0)


class SchlickTransmitted(AbstractFresnel):
    """Schlick's approximation right on both sides of an interface:
    :func:`fresnelfit.fresnel.schlick_ior` ``(cos, ior, ior_outside)``."""

    ior: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, ior, ior_outside=1.0):
        self.ior = _leaf(ior, "ior", lo=0.0, lo_open=True, meaning="a refractive index")
        self.ior_outside = _leaf(
            ior_outside, "ior_outside", lo=0.0, lo_open=True, meaning="a refractive index"
        )

    def __call__(self, cos_theta):
        return _fr.schlick_ior(cos_theta, self.ior, self.ior_outside)


class Conductor(AbstractFresnel):
    """The exact conductor reflectance :func:`fresnelfit.fresnel.conductor` ``(cos, eta, k,
    ior_outside)`` (``eta``, ``k`` usually per channel)."""

    eta: Float[Array, "*#c"]
    k: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, eta, k, ior_outside=1.0):
        self.eta = _leaf(eta, "eta", lo=0.0, lo_open=True, meaning="a refractive index")
        self.k = _leaf(k, "k", lo=0.0, meaning="extinction coefficient")
        self.ior_outside = _leaf(
            ior_outside, "ior_outside", lo=0.0, lo_open=True, meaning="a refractive index"
        )

    def __call__(self, cos_theta):
        return _fr.conductor(cos_theta, self.eta, self.k, self.ior_outside)


class F82Tint(AbstractFresnel):
    """Hoffman's F82-tint model :func:`fresnelfit.fresnel.f82_tint` ``(cos, r0, tint)``."""

    r0: Float[Array, "*#c"]
    tint: Float[Array, "*#c"]

    def __init__(self, r0, tint):
        self.r0 = _leaf(r0, "r0", lo=0.0, hi=1.0, meaning="reflectance at normal incidence")
        self.tint = _leaf(tint, "tint", lo=0.0, meaning="F82 tint")

    @classmethod
    def from_conductor(cls, eta, k, ior_outside=1.0) -> F82Tint:
        """The ``(r0, tint)`` of :func:`fresnelfit.fresnel.f82_tint_from_conductor`."""
        return cls(*_fr.f82_tint_from_conductor(eta, k, ior_outside))

    def __call__(self, cos_theta):
        return _fr.f82_tint(cos_theta, self.r0, self.tint)


class ConstantFresnel(AbstractFresnel):
    """A reflectance ``f`` independent of angle; ``ConstantFresnel(1.0)`` is a perfect mirror."""

    f: Float[Array, "*#c"]

    def __init__(self, f):
        self.f = _leaf(f, "f", lo=0.0, hi=1.0, meaning="a reflectance")

    def __call__(self, cos_theta):
        return self.f + jnp.zeros(jnp.shape(cos_theta), self.f.dtype)


def fresnel_diffuse_reflectance(eta: Float[ArrayLike, "*#batch"]) -> Float[Array, "*batch"]:
    r"""Mitsuba 3's fit of the diffuse Fresnel reflectance ``F_dr(eta) = 2 int_0^1 F(mu; eta) mu
    dmu`` (``fresnel_diffuse_reflectance`` in Mitsuba's ``fresnel.h``), ``eta`` the relative IOR.

    For ``eta < 1`` the fit of Egan and Hilgeman (1973),
    ``-1.4399 eta^2 + 0.7099 eta + 0.6681 + 0.0636 / eta``; otherwise that of d'Eon and Irving
    (2011), a quintic in ``x = 1 / eta``:
    ``0.919317 - 3.4793 x + 6.75335 x^2 - 7.80989 x^3 + 4.98554 x^4 - 1.36881 x^5``.
    ``fresnel_diffuse_reflectance(1 / 1.5) = 0.596811`` (quadrature, by mpmath: 0.596346): this is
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


# ---- material -----------------------------------------------------------------------------


class Material(eqx.Module):
    """Parameters of a coated (or plastic) surface; every float is a differentiable leaf.

    **Fields:** ``kd``, the diffuse albedo, and ``ks``, the specular colour (a scale on the
    Fresnel-weighted reflection), each a scalar or per channel ``[C]``, in [0, 1] (checked when
    concrete: values outside break energy conservation; traced values are neither checked nor
    clamped, so a fit may leave the range); ``exponent``, the normalized Phong exponent of the
    specular lobe (> 0), or ``None`` for a perfect mirror; ``fresnel``, the Fresnel model
    (default :class:`Dielectric` ``(1.5)``).
    """

    kd: Float[Array, "*#c"]
    ks: Float[Array, "*#c"]
    exponent: Float[Array, ""] | None
    fresnel: AbstractFresnel

    def __init__(self, kd, ks=1.0, exponent=None, fresnel: AbstractFresnel | None = None):
        self.kd = _leaf(kd, "kd", lo=0.0, hi=1.0, meaning="diffuse albedo")
        self.ks = _leaf(ks, "ks", lo=0.0, hi=1.0, meaning="specular colour")
        for name, x in (("kd", self.kd), ("ks", self.ks)):
            if x.ndim > 1:
                raise ValueError(f"{name} must be a scalar or a per-channel [C]; got {x.shape}")
        if exponent is None:
            self.exponent = None
        else:
            self.exponent = _leaf(
                exponent, "exponent", lo=0.0, lo_open=True, meaning="a Phong exponent"
            )
            if self.exponent.ndim != 0:
                raise ValueError(f"exponent must be a scalar; got shape {self.exponent.shape}")
        fresnel = Dielectric(1.5) if fresnel is None else fresnel
        if not isinstance(fresnel, AbstractFresnel):
            raise TypeError(
                f"fresnel must be a Fresnel model (Dielectric, Schlick, ...); got "
                f"{type(fresnel).__name__}"
            )
        self.fresnel = fresnel


# ---- environment --------------------------------------------------------------------------

_IRRADIANCE = ("sh", "brute")
_SPECULAR = ("exact", "chain")
_CHUNK = 256  # pixels per chunk of a brute-force sum: memory is chunk x texels floats
_QUAD_NODES = 64  # Gauss-Legendre nodes on [0, 1] for the zonal kernels' Legendre factors


def _gauss_legendre_01(n: int):
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1), 0.5 * w


def _legendre_table(t: np.ndarray, bands: int) -> np.ndarray:
    """``P_l(t)`` for ``l = 0..bands``: ``[bands + 1, len(t)]`` (float64)."""
    out = np.zeros((bands + 1, t.size))
    out[0] = 1
    if bands >= 1:
        out[1] = t
    for l in range(2, bands + 1):  # noqa: E741
        out[l] = ((2 * l - 1) * t * out[l - 1] - (l - 1) * out[l - 2]) / l
    return out


def _chunked(fn, q: Array) -> Array:
    return jax.lax.map(fn, q, batch_size=_CHUNK) if q.shape[0] > _CHUNK else fn(q)


class Environment(eqx.Module):
    r"""An environment map and what shading needs of it, computed once and reused.

    **Arguments:** ``map``, any :class:`~fresnelfit.envmap.AbstractEnvMap`;
    ``irradiance``: ``"sh"`` (default; the map's SH coefficients up to band ``bands`` are
    projected once and convolved with the kernel, Ramamoorthi and Hanrahan for ``bands=2``) or
    ``"brute"`` (the exact sum over every texel, per lookup: :func:`prefilter.irradiance_at`
    with ``method="brute"``); ``bands`` (default 2); ``specular``: ``"exact"`` (default;
    :func:`prefilter.phong_at`, the sum over every texel, differentiable in the exponent and
    the texels; its cost is lookups x texels, so use it on small maps, e.g. a 6 x 32^2 cube,
    or for references) or ``"chain"`` (a :class:`~fresnelfit.prefilter.PrefilteredChain` built once
    with :func:`prefilter.chain` ``(map, levels=chain_levels)``, looked up with trilinear
    blending in ``log2(exponent)``: cheap and differentiable in the exponent, for fitting).

    The object is a pytree: pass it through ``jit``/``grad`` freely (options are static).
    """

    map: AbstractEnvMap
    coefficients: Float[Array, "K C"] | None
    chain: prefilter.PrefilteredChain | None
    table: prefilter.PhongTable | None
    irradiance_method: str = eqx.field(static=True)
    specular_method: str = eqx.field(static=True)
    bands: int = eqx.field(static=True)

    def __init__(
        self,
        map: AbstractEnvMap,
        *,
        irradiance: str = "sh",
        bands: int = 2,
        specular: str = "exact",
        chain_levels: int = 8,
    ):
        if not isinstance(map, AbstractEnvMap):
            raise TypeError(f"map must be an environment map; got {type(map).__name__}")
        if irradiance not in _IRRADIANCE:
            raise ValueError(f"irradiance must be one of {_IRRADIANCE}; got {irradiance!r}")
        if specular not in _SPECULAR:
            raise ValueError(f"specular must be one of {_SPECULAR}; got {specular!r}")
        if isinstance(bands, bool) or not isinstance(bands, int | np.integer) or bands < 0:
            raise ValueError(f"bands must be a non-negative integer; got {bands!r}")
        self.map = map
        self.irradiance_method = irradiance
        self.specular_method = specular
        self.bands = int(bands)
        self.coefficients = sh.project(map, self.bands) if irradiance == "sh" else None
        self.chain = prefilter.chain(map, levels=chain_levels) if specular == "chain" else None
        self.table = None

    def with_lookups(self, r: Float[ArrayLike, "*batch 3"]) -> Environment:
        """This environment with :meth:`specular` precomputed at the reflection directions
        ``r`` for every exponent (a :class:`~fresnelfit.prefilter.PhongTable`; ``"exact"``
        specular only): what fitting an exponent to images of fixed geometry wants, since
        every iteration looks up the same directions.  Its :meth:`specular` must then be
        called with these directions (same shape; their values are assumed, not checked)."""
        if self.specular_method != "exact":
            raise ValueError(
                "with_lookups tabulates the exact Phong sum; this environment's specular is "
                f"{self.specular_method!r}, which is cheap already"
            )
        table = prefilter.phong_table(self.map, r)
        return eqx.tree_at(lambda e: e.table, self, table, is_leaf=lambda x: x is None)

    @property
    def channels(self) -> int:
        return self.map.channels

    def radiance(self, d: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch C"]:
        """The map's radiance in directions ``d`` (bilinear: :meth:`AbstractEnvMap.sample`)."""
        return self.map.sample(d)

    def specular(
        self, r: Float[ArrayLike, "*batch 3"], exponent: Float[ArrayLike, ""] | None
    ) -> Float[Array, "*batch C"]:
        """The Phong-prefiltered radiance ``P_s(r)`` (:mod:`fresnelfit.prefilter`) about the
        reflection directions ``r``; ``exponent=None`` is a mirror: :meth:`radiance` ``(r)``."""
        if exponent is None:
            return self.radiance(r)
        check_range(exponent, "exponent", lo=0.0, lo_open=True, meaning="a Phong exponent")
        if self.specular_method == "chain":
            check_directions(r, "r")
            return self.chain.sample(r, exponent)
        if self.table is not None:
            if tuple(jnp.shape(r)[:-1]) != self.table.shape:
                raise ValueError(
                    f"r must be the {list(self.table.shape)} directions this environment was "
                    f"tabulated at (with_lookups); got shape {list(jnp.shape(r))}"
                )
            return self.table(exponent)
        return prefilter.phong_at(self.map, r, exponent)

    def irradiance(self, n: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch C"]:
        """Irradiance ``E(n) = int L(l) max(0, n . l) dl`` at unit normals ``n`` (radiance
        times steradians); a diffuse surface of albedo ``kd`` reflects ``kd E / pi``."""
        n = _unit(n, "n")
        if self.irradiance_method == "brute":
            return prefilter.irradiance_at(self.map, n, method="brute")
        coeffs = sh.irradiance_coefficients(self.coefficients)
        return sh.evaluate(coeffs, n.astype(coeffs.dtype))

    def weighted_irradiance(
        self, n: Float[ArrayLike, "*batch 3"], weight: Callable[[Array], Array]
    ) -> Float[Array, "*batch C"]:
        r"""``G(n) = int_H w(n . l) L(l) (n . l) dl``: irradiance with a cosine weight ``w``.

        ``weight(c)`` maps cosines ``c`` in [0, 1] (any shape) to ``c.shape + (1,)`` or
        ``c.shape + (C,)`` (per-channel weights); it is only evaluated on [0, 1] (the kernel
        ``k(c) = w(c) max(c, 0)`` vanishes below the horizon).  With ``irradiance="sh"``, ``k``
        is projected on the Legendre polynomials (Funk-Hecke factors
        ``A_l = 2 pi int_0^1 k(t) P_l(t) dt`` by 64-point Gauss-Legendre quadrature, so ``w``
        may be traced: the factors are differentiable in its parameters) and convolved with
        the map's SH coefficients up to ``bands``; with ``"brute"`` it is the sum
        ``sum_i Omega_i L_i k(n . d_i)`` over the texels.  ``w = 1`` gives :meth:`irradiance`.
        """
        n = _unit(n, "n")
        if self.irradiance_method == "brute":
            return self._weighted_brute(n, weight)
        coeffs = self.coefficients
        t, w = _gauss_legendre_01(_QUAD_NODES)
        p = _legendre_table(t, self.bands)  # [L+1, Q]
        k = weight(jnp.asarray(t, coeffs.dtype)) * jnp.asarray(t, coeffs.dtype)[:, None]  # [Q, c]
        factors = 2 * math.pi * jnp.einsum("lq,qc->lc", jnp.asarray(p * w, k.dtype), k)
        reps = np.array([2 * l + 1 for l in range(self.bands + 1)])  # noqa: E741
        per_coeff = jnp.repeat(factors, reps, axis=0, total_repeat_length=coeffs.shape[0])
        g = coeffs * per_coeff  # float64 when the weight is (x64), though the map is float32
        return sh.evaluate(g, n.astype(g.dtype))

    def _weighted_brute(self, n: Array, weight) -> Array:
        m = self.map
        d = m.texel_directions().reshape(-1, 3)
        d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
        omega_l = m.solid_angles().reshape(-1, 1) * m.levels[0].reshape(-1, m.channels)  # [T, C]

        def rows(q):
            c = q.astype(d.dtype) @ d.T  # [P, T]
            c = _clamp01(c)
            k = weight(c) * c[..., None]  # [P, T, c]
            return jnp.einsum("...tc,tc->...c", k, omega_l)  # one row (lax.map) or a block

        flat = n.reshape(-1, 3)
        return _chunked(rows, flat).reshape(*n.shape[:-1], m.channels)


# ---- shaders ------------------------------------------------------------------------------


class ShadingBuffers(NamedTuple):
    """Per-pixel quantities for fitting: ``fresnel`` ``F(cos)`` ``[..., c]`` (c = 1 or C),
    ``reflection`` ``r = reflect(v, n)`` ``[..., 3]`` and ``cos_view``
    ``clamp(n . v, 0, 1)`` ``[...]``."""

    fresnel: Float[Array, "*batch c"]
    reflection: Float[Array, "*batch 3"]
    cos_view: Float[Array, "*batch"]


def _check_channels(material: Material, fresnel_params, channels: int) -> None:
    for name, x in (("kd", material.kd), ("ks", material.ks), *fresnel_params):
        shape = jnp.shape(x)
        if len(shape) > 1 or (len(shape) == 1 and shape[0] not in (1, channels)):
            raise ValueError(
                f"{name} must be a scalar or have {channels} channels (the environment's); "
                f"got shape {tuple(shape)}"
            )


def _fresnel_leaves(model: AbstractFresnel):
    out = []
    for f in dataclasses.fields(model):
        x = getattr(model, f.name)
        if isinstance(x, jax.Array | np.ndarray):
            out.append((f"fresnel.{f.name}", x))
    return out


def _geometry(material: Material, normal, view) -> tuple[Array, ShadingBuffers]:
    n = _unit(normal, "normal")
    v = _unit(view, "view")
    n, v = _same_dtype(*jnp.broadcast_arrays(n, v))
    c = _dot(n, v)
    r = 2 * c[..., None] * n - v
    cos = _clamp01(c)
    return n, ShadingBuffers(material.fresnel(cos[..., None]), r, cos)


class AbstractShader(eqx.Module):
    """Base of the environment shaders (:class:`Coated`, :class:`Plastic`): Modules called as
    ``shader(normal, view) -> [..., C]`` whose :class:`Material` and :class:`Environment` are
    pytree leaves.  :func:`fresnelfit.render.render` calls such a shader with the interpolated
    normal and the view direction of every sample."""

    material: eqx.AbstractVar[Material]
    environment: eqx.AbstractVar[Environment]

    def buffers(
        self, normal: Float[ArrayLike, "*#batch 3"], view: Float[ArrayLike, "*#batch 3"]
    ) -> ShadingBuffers:
        """The per-pixel Fresnel term, reflection direction and view cosine
        (:class:`ShadingBuffers`)."""
        return _geometry(self.material, normal, view)[1]

    def _specular(self, r: Array) -> Array:
        return self.environment.specular(r, self.material.exponent)


class Coated(AbstractShader):
    r"""The lecture's diffuse surface under a shiny coating, lit by an environment.

    With ``F = F(cos)``, ``cos = clamp(n . v, 0, 1)`` (dimensionless), the outgoing radiance is

    $$L_o = (1 - F)\, k_d\, \frac{E(n)}{\pi} + F\, k_s\, S(r; s),$$

    i.e. the reflectance ``k = (1 - F) kd + F ks`` split between a diffuse and a specular
    term: ``kd`` the diffuse albedo and ``ks`` the specular colour (dimensionless,
    :class:`Material`); ``E(n)`` the irradiance along the normal
    (:meth:`Environment.irradiance`, radiance times steradians, so ``E / pi`` is radiance);
    ``S(r; s)`` the normalized-Phong-prefiltered radiance about the reflection direction
    ``r = reflect(v, n)`` with exponent ``s`` (:meth:`Environment.specular`; the radiance
    ``L(r)`` itself for a mirror, ``s = None``), in the map's radiance units.  Under a uniform
    environment of radiance 1 with ``kd = ks = 1`` the result is exactly 1 for any ``F``.

    Call as ``shader(normal, view)`` with unit ``[..., 3]`` arrays (broadcasting; ``view``
    from the surface toward the eye); returns ``[..., C]``.
    """

    material: Material
    environment: Environment

    def __init__(self, material: Material, environment: Environment):
        _check_shader_args(material, environment)
        self.material = material
        self.environment = environment

    def __call__(
        self, normal: Float[ArrayLike, "*#batch 3"], view: Float[ArrayLike, "*#batch 3"]
    ) -> Float[Array, "*batch C"]:
        n, b = _geometry(self.material, normal, view)
        m = self.material
        diffuse = m.kd * self.environment.irradiance(n) / math.pi
        specular = m.ks * self._specular(b.reflection)
        return (1 - b.fresnel) * diffuse + b.fresnel * specular


class Plastic(AbstractShader):
    r"""Mitsuba 3's ``plastic`` BSDF (``nonlinear=false``) lit by an environment.

    The material's Fresnel model must be :class:`Dielectric`; ``eta = ior / ior_outside``.
    With ``F(c) = fresnel.exact(c, ior, ior_outside)`` and ``c_v = clamp(n . v, 0, 1)``:

    $$L_o = F(c_v)\, k_s\, S(r; s) + \frac{k_d}{\eta^2 (1 - F_{dr,int})} (1 - F(c_v))
            \frac{1}{\pi} \int_H (1 - F(c_o))\, L(o)\, c_o\, do.$$

    ``S`` is as in :class:`Coated` (Mitsuba's plastic is the mirror, ``exponent=None``); the
    last factor is the Fresnel-weighted irradiance ``G(n)`` (radiance times steradians, so
    ``G / pi`` is radiance), :meth:`Environment.weighted_irradiance` with the weight
    ``1 - F(c)`` (SH zonal convolution or brute force, as the environment's ``irradiance``
    option says).  ``kd / (eta^2 (1 - F_dr,int))`` (dimensionless) accounts for the light
    that is scattered diffusely under the coating, bounces between the substrate and the
    interface and leaves it: ``F_dr,int`` is the internal diffuse reflectance of the
    interface, :func:`fresnel_diffuse_reflectance` ``(1 / eta)``, Mitsuba's polynomial fit
    (0.596811 for ``eta = 1.5``; the quadrature ``2 int_0^1 F(mu; 1/eta) mu dmu`` would give
    0.596346 by mpmath), used to match Mitsuba.  Mitsuba's defaults are ``int_ior = 1.49`` and
    ``ext_ior = 1.000277``: pass ``Dielectric(1.49, 1.000277)`` to match a default scene.
    A back-facing pixel (``n . v <= 0``) is shaded as grazing (``F = 1``: ``ks S(r)``), as in
    :class:`Coated`; Mitsuba returns 0 there.
    """

    material: Material
    environment: Environment

    def __init__(self, material: Material, environment: Environment):
        if not isinstance(material, Material) or not isinstance(material.fresnel, Dielectric):
            raise TypeError(
                "Plastic needs a Material whose fresnel is a Dielectric (it needs the IOR); got "
                f"{type(getattr(material, 'fresnel', material)).__name__}"
            )
        _check_shader_args(material, environment)
        self.material = material
        self.environment = environment

    def diffuse_scale(self) -> Array:
        """``1 / (eta^2 (1 - F_dr,int))`` with ``F_dr,int = fresnel_diffuse_reflectance(1/eta)``."""
        eta = self.material.fresnel.eta
        return 1 / (eta * eta * (1 - fresnel_diffuse_reflectance(1 / eta)))

    def fresnel_weighted_irradiance(
        self, normal: Float[ArrayLike, "*batch 3"]
    ) -> Float[Array, "*batch C"]:
        """``G(n) = int_H (1 - F(c_o)) L(o) c_o do`` (see the class docstring)."""
        f = self.material.fresnel
        return self.environment.weighted_irradiance(normal, lambda c: 1 - f(c[..., None]))

    def __call__(
        self, normal: Float[ArrayLike, "*#batch 3"], view: Float[ArrayLike, "*#batch 3"]
    ) -> Float[Array, "*batch C"]:
        n, b = _geometry(self.material, normal, view)
        m = self.material
        g = self.fresnel_weighted_irradiance(n)
        diffuse = m.kd * self.diffuse_scale() * (1 - b.fresnel) * g / math.pi
        return b.fresnel * m.ks * self._specular(b.reflection) + diffuse


def _check_shader_args(material, environment) -> None:
    if not isinstance(material, Material):
        raise TypeError(f"material must be a Material; got {type(material).__name__}")
    if not isinstance(environment, Environment):
        raise TypeError(
            f"environment must be an Environment (wrap a map in Environment(map)); got "
            f"{type(environment).__name__}"
        )
    _check_channels(material, _fresnel_leaves(material.fresnel), environment.channels)
