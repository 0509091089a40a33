"""The Fresnel models as :class:`equinox.Module` pytrees, and the one registry of their names.

A model is a formula of :mod:`fresnelfit.fresnel.formulas` with its parameters as array
leaves: ``model(cos)`` evaluates it, ``jax.grad`` reaches the parameters, and changing a value
does not recompile.  :data:`MODELS` maps each model's ``name`` to its class; the dataset format,
the command line, the studies and the GLSL layer (:mod:`fresnelfit.gl.fresnel`) all read their
names, parameters and formulas from it, so a model is spelled one way everywhere.
"""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from .._numerics import leaf as _leaf
from . import formulas as _fr

__all__ = [
    "MODELS",
    "AbstractFresnel",
    "Conductor",
    "ConstantFresnel",
    "Dielectric",
    "F82Tint",
    "Schlick",
    "SchlickTransmitted",
    "from_name",
]


def _ior_leaf(x, name: str) -> Array:
    return _leaf(x, name, lo=0.0, lo_open=True, meaning="a refractive index")


def _r0_leaf(x) -> Array:
    return _leaf(x, "r0", lo=0.0, hi=1.0, meaning="reflectance at normal incidence")


class AbstractFresnel(eqx.Module):
    """A Fresnel reflectance model: ``F(cos)`` for cosines in [0, 1] (broadcasting).

    Parameters are array leaves (scalars or per channel, e.g. ``[3]``); ``F(cos[..., None])``
    then gives ``[..., C]``.  Cosines are those of :mod:`fresnelfit.fresnel`.  Each concrete
    model names itself (``name``, its key in :data:`MODELS`), its ``parameters`` (the field
    names, in the formula's order) and its ``formula`` (the function of
    :mod:`fresnelfit.fresnel.formulas`, and of :mod:`fresnelfit.gl.fresnel`, it evaluates).
    """

    name: ClassVar[str]
    parameters: ClassVar[tuple[str, ...]]
    formula: ClassVar[str]

    def __call__(self, cos_theta: Float[ArrayLike, "*#batch"]) -> Float[Array, "*batch"]:
        return getattr(_fr, self.formula)(cos_theta, *self.values())

    def values(self) -> tuple[Array, ...]:
        """The parameters' arrays, in :attr:`parameters` order."""
        return tuple(getattr(self, p) for p in self.parameters)


class Dielectric(AbstractFresnel):
    """The exact dielectric reflectance :func:`~fresnelfit.fresnel.exact` ``(cos, ior,
    ior_outside)``: ``ior`` is the (absolute) IOR of the material, ``ior_outside`` that of the
    medium the eye is in (default 1); :attr:`eta` is their ratio."""

    name: ClassVar[str] = "dielectric"
    parameters: ClassVar[tuple[str, ...]] = ("ior", "ior_outside")
    formula: ClassVar[str] = "exact"

    ior: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, ior: Float[ArrayLike, "*#c"], ior_outside: Float[ArrayLike, "*#c"] = 1.0):
        self.ior = _ior_leaf(ior, "ior")
        self.ior_outside = _ior_leaf(ior_outside, "ior_outside")

    @property
    def eta(self) -> Array:
        """The relative IOR ``ior / ior_outside``."""
        return self.ior / self.ior_outside


class Schlick(AbstractFresnel):
    """Schlick's approximation :func:`~fresnelfit.fresnel.schlick` ``(cos, r0)``."""

    name: ClassVar[str] = "schlick"
    parameters: ClassVar[tuple[str, ...]] = ("r0",)
    formula: ClassVar[str] = "schlick"

    r0: Float[Array, "*#c"]

    def __init__(self, r0: Float[ArrayLike, "*#c"]):
        self.r0 = _r0_leaf(r0)

    @classmethod
    def from_ior(cls, ior, ior_outside=1.0) -> Schlick:
        """Schlick with ``r0 = fresnel.r0_from_ior(ior, ior_outside)`` (differentiable in the
        IORs when called under a trace)."""
        return cls(_fr.r0_from_ior(ior, ior_outside))


class SchlickTransmitted(AbstractFresnel):
    """Schlick's approximation right on both sides of an interface:
    :func:`~fresnelfit.fresnel.schlick_ior` ``(cos, ior, ior_outside)``."""

    name: ClassVar[str] = "schlick_transmitted"
    parameters: ClassVar[tuple[str, ...]] = ("ior", "ior_outside")
    formula: ClassVar[str] = "schlick_ior"

    ior: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, ior, ior_outside=1.0):
        self.ior = _ior_leaf(ior, "ior")
        self.ior_outside = _ior_leaf(ior_outside, "ior_outside")


class Conductor(AbstractFresnel):
    """The exact conductor reflectance :func:`~fresnelfit.fresnel.conductor` ``(cos, ior, k,
    ior_outside)``: ``ior + i k`` is the metal's (absolute) complex IOR, usually per channel."""

    name: ClassVar[str] = "conductor"
    parameters: ClassVar[tuple[str, ...]] = ("ior", "k", "ior_outside")
    formula: ClassVar[str] = "conductor"

    ior: Float[Array, "*#c"]
    k: Float[Array, "*#c"]
    ior_outside: Float[Array, "*#c"]

    def __init__(self, ior, k, ior_outside=1.0):
        self.ior = _ior_leaf(ior, "ior")
        self.k = _leaf(k, "k", lo=0.0, meaning="extinction coefficient")
        self.ior_outside = _ior_leaf(ior_outside, "ior_outside")


class F82Tint(AbstractFresnel):
    """Hoffman's F82-tint model :func:`~fresnelfit.fresnel.f82_tint` ``(cos, r0, tint)``."""

    name: ClassVar[str] = "f82_tint"
    parameters: ClassVar[tuple[str, ...]] = ("r0", "tint")
    formula: ClassVar[str] = "f82_tint"

    r0: Float[Array, "*#c"]
    tint: Float[Array, "*#c"]

    def __init__(self, r0, tint):
        self.r0 = _r0_leaf(r0)
        self.tint = _leaf(tint, "tint", lo=0.0, meaning="F82 tint")

    @classmethod
    def from_conductor(cls, ior, k, ior_outside=1.0) -> F82Tint:
        """The ``(r0, tint)`` of :func:`~fresnelfit.fresnel.f82_tint_from_conductor`."""
        return cls(*_fr.f82_tint_from_conductor(ior, k, ior_outside))


class ConstantFresnel(AbstractFresnel):
    """A reflectance ``f`` independent of angle; ``ConstantFresnel(1.0)`` is a perfect mirror."""

    name: ClassVar[str] = "constant"
    parameters: ClassVar[tuple[str, ...]] = ("f",)
    formula: ClassVar[str] = ""

    f: Float[Array, "*#c"]

    def __init__(self, f):
        self.f = _leaf(f, "f", lo=0.0, hi=1.0, meaning="a reflectance")

    def __call__(self, cos_theta):
        return self.f + jnp.zeros(jnp.shape(cos_theta), self.f.dtype)


#: Every Fresnel model by its name: the one spelling of each model for files, the command
#: line, the studies and the GLSL layer.
MODELS: dict[str, type[AbstractFresnel]] = {
    cls.name: cls
    for cls in (Dielectric, Schlick, SchlickTransmitted, Conductor, F82Tint, ConstantFresnel)
}


def from_name(name: str, **values: Any) -> AbstractFresnel:
    """The model :data:`MODELS` ``[name]`` with these parameter values (``ValueError`` naming
    the known models, or the parameters a model takes)."""
    if name not in MODELS:
        raise ValueError(f"Fresnel model must be one of {sorted(MODELS)}; got {name!r}")
    cls = MODELS[name]
    unknown = sorted(set(values) - set(cls.parameters))
    if unknown:
        raise ValueError(
            f"Fresnel model {name!r} takes the parameters {list(cls.parameters)}; got {unknown}"
        )
    return cls(**values)
