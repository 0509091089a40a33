"""Prefiltered maps: a map of the same kind whose texels are the prefiltered values."""

from __future__ import annotations

import jax
import numpy as np

from .. import sh
from .._validate import is_traced
from ..envmap import AbstractEnvMap, from_function
from ._common import (
    _check_irradiance_method,
    _check_map,
    _concrete_exponent,
    _unit_view,
    level_size,
)
from ._fast import _fast
from .brute import blinn_phong_at, irradiance_at, phong_at


def phong(envmap: AbstractEnvMap, exponent, *, size=None, method: str = "auto") -> AbstractEnvMap:
    """A map of the same kind whose texels are the prefiltered values ``P_s`` (module
    docstring) at their directions.

    ``exponent`` in ``(0, MAX_EXPONENT]``.  ``size`` as for
    :func:`fresnelfit.envmap.from_function` (default: the source's).  ``method``: ``"fast"``
    (the guarantee of the module docstring; needs a concrete exponent), ``"brute"``, or
    ``"auto"`` (fast unless the exponent is traced).
    """
    _check_map(envmap)
    s = _concrete_exponent(exponent, method)
    res = level_size(envmap) if size is None else size
    if s is not None:
        return _fast(envmap, s, res)
    return from_function(
        envmap,
        jax.tree_util.Partial(phong_at, envmap, exponent=exponent),
        res,
        rotation=envmap.rotation,
    )


def blinn_phong(
    envmap: AbstractEnvMap, exponent, view, *, size=None, method: str = "auto"
) -> AbstractEnvMap:
    """A map of :func:`blinn_phong_at` indexed by the surface normal, for one fixed ``view``
    (valid only for that view: see :func:`blinn_phong_at`).  ``method`` as for
    :func:`phong` (the fast method also needs a concrete map rotation)."""
    _check_map(envmap)
    v = _unit_view(view)
    s = _concrete_exponent(exponent, method)
    res = level_size(envmap) if size is None else size
    if s is not None and not is_traced(envmap.rotation):
        v_map = np.asarray(envmap.rotation, np.float64).T @ v
        return _fast(envmap, s, res, view=tuple(float(x) for x in v_map))
    fn = jax.tree_util.Partial(blinn_phong_at, envmap, exponent=exponent, view=v)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


def irradiance(envmap: AbstractEnvMap, *, method: str = "sh", bands: int = 2, size=None):
    """An irradiance map of the same kind (each texel: :func:`irradiance_at` its direction)."""
    _check_map(envmap)
    _check_irradiance_method(method, bands)
    res = level_size(envmap) if size is None else size
    if method == "sh":
        # Project once (not once per chunk of texels inside the tabulation).
        coeffs = sh.irradiance_coefficients(sh.project(envmap, bands))
        fn = jax.tree_util.Partial(sh.evaluate, coeffs)
    else:
        fn = jax.tree_util.Partial(irradiance_at, envmap, method=method, bands=bands)
    return from_function(envmap, fn, res, rotation=envmap.rotation)
