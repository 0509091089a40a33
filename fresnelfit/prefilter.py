r"""Prefiltered environment maps: normalized Phong lobes and irradiance (the exact definitions).

**Definitions.**

* The normalized Phong lobe about a lookup direction ``r`` is
  ``(s + 1) / (2 pi) max(0, r . l)^s`` for exponent ``s``; the prefiltered value is
  ``P_s(r) = int L(l) (s + 1) / (2 pi) max(0, r . l)^s dl``.  On a discrete map fresnelfit
  normalizes the lobe by the sum of its discrete weights instead of ``(s + 1) / (2 pi)``, so a
  constant map stays exactly constant (the two agree as the resolution grows):
  ``P_s(r) = sum_i w_i L_i / sum_i w_i`` with ``w_i = Omega_i max(0, r . d_i)^s`` over the
  texels ``i`` (directions ``d_i``, exact solid angles ``Omega_i``).
* Irradiance ``E(n) = int L(l) max(0, n . l) dl``; a diffuse surface of albedo ``kd`` reflects
  ``kd E / pi``.

This module holds the exact (brute-force) sums, chunked so memory stays bounded, and the
spherical-harmonics irradiance (:mod:`fresnelfit.sh`); both are differentiable in the map and
``phong_at`` in the exponent; and :class:`PrefilteredChain`, a ladder of prefiltered maps stored
like a mip chain and sampled smoothly in the exponent.  (The fast prefiltering method of issue
4 is not here yet: :func:`chain` builds its levels by brute force, practical for small maps.)
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import sh
from .envmap import AbstractEnvMap

__all__ = [
    "PrefilteredChain",
    "chain",
    "gloss_exponents",
    "irradiance",
    "irradiance_at",
    "phong",
    "phong_at",
]

_CHUNK = 256  # lookup directions per chunk: memory is chunk x texels floats


def _resolution_of(envmap, level: int = 0):
    """``envmap``'s level-0 size halved ``level`` times, as ``from_function`` takes it:
    ``(H, W)`` for a lat-long map, ``N`` for the others."""
    h, w = (max(1, n >> level) for n in envmap.resolution)
    return (h, w) if envmap.kind == "latlong" else h


def _check_map(envmap) -> None:
    if not isinstance(envmap, AbstractEnvMap):
        raise TypeError(f"envmap must be an environment map; got {type(envmap).__name__}")


def _texels(envmap):
    d = envmap.texel_directions().reshape(-1, 3)
    omega = envmap.solid_angles().reshape(-1)
    radiance = envmap.levels[0].reshape(-1, envmap.channels)
    # Texels outside a disk domain carry no radiance (static mask from the NumPy solid angles,
    # so this also works under jit).
    keep = envmap._solid_angles(*envmap.resolution).reshape(-1) > 0
    if not keep.all():
        d, omega, radiance = d[keep], omega[keep], radiance[keep]
    return d, omega, radiance


def _directions(directions):
    d = jnp.asarray(directions, dtype=jnp.float32)
    if d.ndim < 1 or d.shape[-1] != 3:
        raise ValueError(f"directions must have shape [..., 3]; got {tuple(d.shape)}")
    return d / jnp.linalg.norm(d, axis=-1, keepdims=True)


def _chunked(fn, q: jax.Array) -> jax.Array:
    """``fn`` over rows of ``q[N, 3]`` in chunks of ``_CHUNK`` (bounded memory)."""
    return jax.lax.map(fn, q, batch_size=_CHUNK) if q.shape[0] > _CHUNK else fn(q)


def _phong_rows(q, d, omega, radiance, exponent):
    c = q @ d.T  # [n, texels]
    pos = c > 0
    # w = Omega c^s, as exp(s (log c - log c_max)) per row: the shift cancels in the
    # normalization and keeps huge exponents from underflowing.  Sanitised before the log so
    # that the gradient in s is finite where c <= 0.
    logc = jnp.log(jnp.where(pos, c, 1.0))
    top = jnp.max(jnp.where(pos, logc, -jnp.inf), axis=-1, keepdims=True)
    top = jnp.where(jnp.isfinite(top), top, 0.0)
    w = jnp.where(pos, omega * jnp.exp(exponent * (logc - top)), 0.0)
    total = jnp.sum(w, axis=-1, keepdims=True)
    return (w @ radiance) / jnp.where(total > 0, total, 1.0)


def phong_at(
    envmap: AbstractEnvMap,
    directions: Float[ArrayLike, "*batch 3"],
    exponent: Float[ArrayLike, ""],
) -> Float[Array, "*batch C"]:
    """The exact prefiltered value ``P_s(r)`` (module docstring) at lookup directions.

    A sum over every texel of the map, chunked; differentiable in the map's texels and in
    ``exponent`` (``s > 0``; a traced exponent is not checked).
    """
    _check_map(envmap)
    if not isinstance(exponent, jax.core.Tracer) and not np.all(np.asarray(exponent) > 0):
        raise ValueError(f"exponent must be > 0; got {exponent!r}")
    r = _directions(directions)
    d, omega, radiance = _texels(envmap)
    s = jnp.asarray(exponent, jnp.float32)
    out = _chunked(lambda q: _phong_rows(q, d, omega, radiance, s), r.reshape(-1, 3))
    return out.reshape(*r.shape[:-1], envmap.channels)


def phong(envmap: AbstractEnvMap, exponent, *, resolution=None) -> AbstractEnvMap:
    """A map of the same kind whose texels are :func:`phong_at` of their directions (brute
    force: every source texel for every target texel).  ``resolution`` as for
    :func:`fresnelfit.envmap.from_function` (default: the source's)."""
    from .envmap import from_function

    _check_map(envmap)
    res = _resolution_of(envmap) if resolution is None else resolution
    return from_function(
        envmap,
        jax.tree_util.Partial(phong_at, envmap, exponent=exponent),
        res,
        rotation=envmap.rotation,
    )


def _irradiance_rows(q, d, omega, radiance):
    return (jnp.maximum(q @ d.T, 0.0) * omega) @ radiance


def irradiance_at(
    envmap: AbstractEnvMap,
    normals: Float[ArrayLike, "*batch 3"],
    *,
    method: str = "sh",
    bands: int = 2,
) -> Float[Array, "*batch C"]:
    """Irradiance ``E(n)`` at normals: ``method="brute"`` sums every texel (exact for the
    map); ``"sh"`` convolves the map's spherical harmonics up to ``bands`` (2: Ramamoorthi and
    Hanrahan's 9 coefficients) with the clamped cosine."""
    _check_map(envmap)
    n = _directions(normals)
    if method == "brute":
        d, omega, radiance = _texels(envmap)
        out = _chunked(lambda q: _irradiance_rows(q, d, omega, radiance), n.reshape(-1, 3))
        return out.reshape(*n.shape[:-1], envmap.channels)
    if method == "sh":
        coeffs = sh.irradiance_coefficients(sh.project(envmap, bands))
        return sh.evaluate(coeffs, n)
    raise ValueError(f"method must be 'sh' or 'brute'; got {method!r}")


def irradiance(envmap: AbstractEnvMap, *, method: str = "sh", bands: int = 2, resolution=None):
    """An irradiance map of the same kind (each texel: :func:`irradiance_at` its direction)."""
    from .envmap import from_function

    _check_map(envmap)
    res = _resolution_of(envmap) if resolution is None else resolution
    fn = jax.tree_util.Partial(irradiance_at, envmap, method=method, bands=bands)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


def gloss_exponents(levels: int, *, gloss_scale: float = 10.0, gloss_bias: float = 1.0, size=None):
    """cmft's exponent ladder: ``n_l = 2^(gloss_scale g + gloss_bias)``, ``g = 1 - l/(levels-1)``.

    Level 0 is the sharpest.  With ``size`` (the level-0 face size), ``levels`` is clamped to
    ``log2(size) + 1`` as cmft does.  Returns a tuple of floats.
    """
    if not isinstance(levels, int) or levels < 1:
        raise ValueError(f"levels must be a positive integer; got {levels!r}")
    if size is not None:
        levels = min(levels, int(math.log2(size)) + 1)
    if levels == 1:
        return (2.0 ** (gloss_scale + gloss_bias),)
    return tuple(
        2.0 ** (gloss_scale * (1 - level / (levels - 1)) + gloss_bias) for level in range(levels)
    )


class PrefilteredChain(eqx.Module):
    """Prefiltered maps for a ladder of Phong exponents, the blurrier ones at lower resolution.

    ``maps[l]`` is the map prefiltered with ``exponents[l]`` (decreasing: level 0 is the
    sharpest).  :meth:`sample` finds the level coordinate of an exponent by piecewise-linear
    interpolation of ``log2(exponent)`` between the levels' ``log2(exponents)`` and blends the
    bilinear lookups of the two levels around it, so it is continuous and differentiable in the
    exponent; exponents outside the ladder clamp to its ends.
    """

    maps: tuple[AbstractEnvMap, ...]
    exponents: tuple[float, ...] = eqx.field(static=True)

    def __check_init__(self):
        if len(self.maps) != len(self.exponents) or not self.maps:
            raise ValueError("maps and exponents must be non-empty and of the same length")
        e = np.asarray(self.exponents)
        if np.any(e <= 0) or np.any(np.diff(e) >= 0):
            raise ValueError(f"exponents must be positive and decreasing; got {self.exponents}")

    def level_of(self, exponent) -> jax.Array:
        """The (fractional) level coordinate of ``exponent``."""
        log_e = np.log2(np.asarray(self.exponents))[::-1]  # increasing, for interp
        levels = np.arange(len(self.exponents), dtype=np.float32)[::-1]
        s = jnp.log2(jnp.asarray(exponent, jnp.float32))
        return jnp.interp(s, jnp.asarray(log_e, jnp.float32), jnp.asarray(levels))

    def sample(self, directions, exponent) -> jax.Array:
        """Prefiltered radiance in ``directions`` for ``exponent`` (scalar or per direction)."""
        lam = self.level_of(exponent)[..., None]
        out = 0.0
        for level, m in enumerate(self.maps):
            weight = jnp.maximum(0.0, 1.0 - jnp.abs(lam - level))
            out = out + weight * m.sample(directions)
        return out


def chain(
    envmap: AbstractEnvMap,
    *,
    levels: int = 8,
    exponents=None,
    gloss_scale: float = 10.0,
    gloss_bias: float = 1.0,
) -> PrefilteredChain:
    """A :class:`PrefilteredChain` of ``envmap``: level ``l`` at resolution ``N / 2^l`` with the
    exponents of :func:`gloss_exponents` (or ``exponents``, decreasing), by brute force."""
    _check_map(envmap)
    n = envmap.resolution[0]
    if exponents is None:
        exponents = gloss_exponents(levels, gloss_scale=gloss_scale, gloss_bias=gloss_bias, size=n)
    exponents = tuple(float(e) for e in exponents)
    maps = []
    for level, e in enumerate(exponents):
        maps.append(phong(envmap, e, resolution=_resolution_of(envmap, level)))
    return PrefilteredChain(tuple(maps), exponents)
