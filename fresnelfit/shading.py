r"""Per-pixel shading: reflection geometry, materials and the environment shaders.

Everything here is pure and per pixel: a shader maps each sample's inputs
(:class:`ShadingInputs`: world position, unit normal, attributes and view direction, arrays
``[..., 3]``) to outgoing radiance ``[..., C]``.  This module knows nothing about rasterization
(it imports neither :mod:`fresnelfit.raster` nor :mod:`fresnelfit.render`), nor about how the
environment's irradiance and prefiltered radiance are computed (:mod:`fresnelfit.lighting`);
the Fresnel models are :mod:`fresnelfit.fresnel`'s.

**The shader protocol.**  A shader is any callable ``shader(inputs: ShadingInputs) -> [...,
C]``: :func:`fresnelfit.render.shade` calls it on every sample.  The environment shaders
(:class:`Coated`, :class:`Plastic`) are :class:`AbstractShader` Modules whose
:class:`Material` and :class:`~fresnelfit.lighting.Environment` are pytree leaves; their
per-pixel math is also callable directly as ``shader.radiance(view, normal)``.

**Vector conventions.**  All vectors are world-space ``[..., 3]``, and every function that takes
a direction pair takes it in the order ``(view, normal)`` (as :func:`reflect` ``(v, n)``).
``n`` is the unit surface normal, ``v`` the unit direction *from the surface toward the eye*.
The mirror direction ``r = reflect(v, n) = 2 (n . v) n - v`` points from the surface toward the
environment, the direction whose radiance a mirror shows.  The cosine used for Fresnel terms is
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
recompile a jitted function that takes the shader as an argument.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from ._numerics import as_float, float_dtype, safe_sqrt, unit
from ._numerics import leaf as _leaf
from ._validate import check_range
from .fresnel import AbstractFresnel, Dielectric, diffuse_reflectance
from .lighting import Environment

__all__ = [
    "SHADERS",
    "AbstractShader",
    "Coated",
    "Material",
    "Plastic",
    "ShadingBuffers",
    "ShadingInputs",
    "reflect",
    "refract",
]


class ShadingInputs(NamedTuple):
    """What a shader sees at each sample: world ``position`` ``[..., 3]``, unit ``normal``
    ``[..., 3]`` (None without mesh normals), the scene's interpolated ``attributes``
    ``[..., K]`` (None without attributes) and the unit ``view`` direction ``[..., 3]`` from
    the surface point toward the eye (toward the centre for
    :func:`fresnelfit.render.render_cube` and :func:`~fresnelfit.render.render_dual_paraboloid`).
    At samples no triangle covers, ``normal`` equals ``view`` and ``position``/``attributes``
    are 0 (the background replaces what the shader returns there)."""

    position: Float[Array, "*batch 3"]
    normal: Float[Array, "*batch 3"] | None
    attributes: Float[Array, "*batch K"] | None
    view: Float[Array, "*batch 3"]


# ---- vectors ------------------------------------------------------------------------------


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
    v, n = _same_dtype(unit(v, "v"), unit(n, "n"))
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
    v, n = _same_dtype(unit(v, "v"), unit(n, "n"))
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


# ---- material -----------------------------------------------------------------------------


class Material(eqx.Module):
    """Parameters of a coated (or plastic) surface; every float is a differentiable leaf.

    **Fields:** ``kd``, the diffuse albedo, and ``ks``, the specular colour (a scale on the
    Fresnel-weighted reflection), each a scalar or per channel ``[C]``, in [0, 1] (checked when
    concrete: values outside break energy conservation; traced values are neither checked nor
    clamped, so a fit may leave the range); ``exponent``, the normalized Phong exponent of the
    specular lobe (> 0), or ``None`` for a perfect mirror; ``fresnel``, the Fresnel model
    (default :class:`~fresnelfit.fresnel.Dielectric` ``(1.5)``).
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
    return [(f"fresnel.{p}", getattr(model, p)) for p in model.parameters]


def _geometry(material: Material, view, normal) -> tuple[Array, ShadingBuffers]:
    n = unit(normal, "normal")
    v = unit(view, "view")
    n, v = _same_dtype(*jnp.broadcast_arrays(n, v))
    c = _dot(n, v)
    r = 2 * c[..., None] * n - v
    cos = _clamp01(c)
    return n, ShadingBuffers(material.fresnel(cos[..., None]), r, cos)


class AbstractShader(eqx.Module):
    """Base of the environment shaders (:class:`Coated`, :class:`Plastic`): Modules whose
    :class:`Material` and :class:`~fresnelfit.lighting.Environment` are pytree leaves, called
    as every shader is, ``shader(inputs: ShadingInputs) -> [..., C]`` (the samples' normal and
    view), and directly as ``shader.radiance(view, normal)`` on unit ``[..., 3]`` arrays
    (broadcasting).  The mesh needs normals."""

    material: eqx.AbstractVar[Material]
    environment: eqx.AbstractVar[Environment]

    def __call__(self, inputs: ShadingInputs) -> Float[Array, "*batch C"]:
        if inputs.normal is None:
            raise ValueError(
                f"{type(self).__name__} needs normals: the mesh has none (mesh.vertex_normals)"
            )
        return self.radiance(inputs.view, inputs.normal)

    def radiance(
        self, view: Float[ArrayLike, "*#batch 3"], normal: Float[ArrayLike, "*#batch 3"]
    ) -> Float[Array, "*batch C"]:
        """The outgoing radiance toward ``view`` of a surface of normal ``normal``."""
        raise NotImplementedError

    def buffers(
        self, view: Float[ArrayLike, "*#batch 3"], normal: Float[ArrayLike, "*#batch 3"]
    ) -> ShadingBuffers:
        """The per-pixel Fresnel term, reflection direction and view cosine
        (:class:`ShadingBuffers`)."""
        return _geometry(self.material, view, normal)[1]

    def _specular(self, r: Array) -> Array:
        return self.environment.specular(r, self.material.exponent)


class Coated(AbstractShader):
    r"""The lecture's diffuse surface under a shiny coating, lit by an environment.

    With ``F = F(cos)``, ``cos = clamp(n . v, 0, 1)`` (dimensionless), the outgoing radiance is

    $$L_o = (1 - F)\, k_d\, \frac{E(n)}{\pi} + F\, k_s\, S(r; s),$$

    i.e. the reflectance ``k = (1 - F) kd + F ks`` split between a diffuse and a specular
    term: ``kd`` the diffuse albedo and ``ks`` the specular colour (dimensionless,
    :class:`Material`); ``E(n)`` the irradiance along the normal
    (:meth:`~fresnelfit.lighting.Environment.irradiance`, radiance times steradians, so
    ``E / pi`` is radiance); ``S(r; s)`` the normalized-Phong-prefiltered radiance about the
    reflection direction ``r = reflect(v, n)`` with exponent ``s``
    (:meth:`~fresnelfit.lighting.Environment.specular`; the radiance ``L(r)`` itself for a
    mirror, ``s = None``), in the map's radiance units.  Under a uniform
    environment of radiance 1 with ``kd = ks = 1`` the result is exactly 1 for any ``F``.

    ``shader.radiance(view, normal)`` on unit ``[..., 3]`` arrays (broadcasting; ``view``
    from the surface toward the eye) returns ``[..., C]``; ``shader(inputs)`` is the same at
    every sample of a render.
    """

    material: Material
    environment: Environment

    def __init__(self, material: Material, environment: Environment):
        _check_shader_args(material, environment)
        self.material = material
        self.environment = environment

    def radiance(
        self, view: Float[ArrayLike, "*#batch 3"], normal: Float[ArrayLike, "*#batch 3"]
    ) -> Float[Array, "*batch C"]:
        n, b = _geometry(self.material, view, normal)
        m = self.material
        diffuse = m.kd * self.environment.irradiance(n) / math.pi
        specular = m.ks * self._specular(b.reflection)
        return (1 - b.fresnel) * diffuse + b.fresnel * specular


class Plastic(AbstractShader):
    r"""Mitsuba 3's ``plastic`` BSDF (``nonlinear=false``) lit by an environment.

    The material's Fresnel model must be a :class:`~fresnelfit.fresnel.Dielectric`;
    ``eta = ior / ior_outside``.  With ``F(c) = fresnel.exact(c, ior, ior_outside)`` and
    ``c_v = clamp(n . v, 0, 1)``:

    $$L_o = F(c_v)\, k_s\, S(r; s) + \frac{k_d}{\eta^2 (1 - F_{dr,int})} (1 - F(c_v))
            \frac{1}{\pi} \int_H (1 - F(c_o))\, L(o)\, c_o\, do.$$

    ``S`` is as in :class:`Coated` (Mitsuba's plastic is the mirror, ``exponent=None``); the
    last factor is the Fresnel-weighted irradiance ``G(n)`` (radiance times steradians, so
    ``G / pi`` is radiance), the environment's
    :meth:`~fresnelfit.lighting.Environment.weighted_irradiance` with the weight ``1 - F(c)``
    (by its irradiance strategy: SH zonal convolution or brute force).
    ``kd / (eta^2 (1 - F_dr,int))`` (dimensionless) accounts for the light that is scattered
    diffusely under the coating, bounces between the substrate and the interface and leaves
    it: ``F_dr,int`` is the internal diffuse reflectance of the interface,
    :func:`fresnelfit.fresnel.diffuse_reflectance` ``(1 / eta)``, Mitsuba's polynomial fit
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
        """``1 / (eta^2 (1 - F_dr,int))`` with ``F_dr,int = diffuse_reflectance(1/eta)``."""
        eta = self.material.fresnel.eta
        return 1 / (eta * eta * (1 - diffuse_reflectance(1 / eta)))

    def fresnel_weighted_irradiance(
        self, normal: Float[ArrayLike, "*batch 3"]
    ) -> Float[Array, "*batch C"]:
        """``G(n) = int_H (1 - F(c_o)) L(o) c_o do`` (see the class docstring)."""
        f = self.material.fresnel
        return self.environment.weighted_irradiance(normal, lambda c: 1 - f(c[..., None]))

    def radiance(
        self, view: Float[ArrayLike, "*#batch 3"], normal: Float[ArrayLike, "*#batch 3"]
    ) -> Float[Array, "*batch C"]:
        n, b = _geometry(self.material, view, normal)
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


#: The environment shaders by the names files and the command line use.
SHADERS: dict[str, type[AbstractShader]] = {"coated": Coated, "plastic": Plastic}
