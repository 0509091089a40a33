"""Prefiltered chains: maps for a ladder of Phong exponents, looked up between them."""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _programs
from .._validate import is_traced
from ..envmap import AbstractEnvMap
from ._common import (
    _MAX_LEVELS,
    MAX_EXPONENT,
    _check_exponent,
    _check_map,
    _check_method,
    _clamp,
    level_size,
)
from .maps import phong


def _real(x, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a real number; got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite; got {x!r}")
    return v


def gloss_exponents(levels: int, *, gloss_scale: float = 10.0, gloss_bias: float = 1.0, size=None):
    """cmft's exponent ladder: ``n_l = 2^(gloss_scale g + gloss_bias)``, ``g = 1 - l/(levels-1)``.

    Level 0 is the sharpest.  With ``size`` (the level-0 face size), ``levels`` is clamped to
    ``log2(size) + 1`` as cmft does.  Returns a tuple of floats.

    ``levels`` is an integer in ``[1, 64]`` (a chain halves its resolution per level);
    ``gloss_scale`` (``> 0`` for more than one level, so that the ladder decreases) and
    ``gloss_bias`` are finite, and every exponent must be one :func:`phong` accepts:
    ``gloss_scale + gloss_bias <= log2(MAX_EXPONENT) = 13.29`` and ``2^gloss_bias > 0``.
    """
    if isinstance(levels, bool) or not isinstance(levels, int | np.integer) or levels < 1:
        raise ValueError(f"levels must be a positive integer; got {levels!r}")
    if levels > _MAX_LEVELS:
        raise ValueError(
            f"levels must be at most {_MAX_LEVELS} (each level halves the resolution); "
            f"got {levels!r}"
        )
    scale = _real(gloss_scale, "gloss_scale")
    bias = _real(gloss_bias, "gloss_bias")
    if size is not None:
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise ValueError(f"size must be a positive integer; got {size!r}")
        levels = min(int(levels), int(size).bit_length())  # log2(size) + 1, exactly
    levels = int(levels)
    if levels > 1 and not scale > 0:
        raise ValueError(f"gloss_scale must be > 0 for a decreasing ladder; got {gloss_scale!r}")
    top = max(scale, 0.0) + bias if levels > 1 else scale + bias
    if top > math.log2(MAX_EXPONENT):
        raise ValueError(
            f"gloss_scale + gloss_bias = {top:g} gives a sharpest exponent 2^{top:g}, above "
            f"{MAX_EXPONENT:g} (the largest prefilter.phong accepts: log2 = "
            f"{math.log2(MAX_EXPONENT):.4g}; cmft's defaults are 10 and 1)"
        )
    low = bias if levels > 1 else top
    if 2.0**low <= 0:
        raise ValueError(f"gloss_bias = {bias:g} gives an exponent 2^{low:g} that is 0 in floats")
    if levels == 1:
        return (2.0**top,)
    return tuple(2.0 ** (scale * (1 - level / (levels - 1)) + bias) for level in range(levels))


class PrefilteredChain(eqx.Module):
    """Prefiltered maps for a ladder of Phong exponents, the blurrier ones at lower resolution.

    ``maps[l]`` is the map prefiltered with ``exponents[l]`` (decreasing: level 0 is the
    sharpest).  :meth:`sample` finds the level coordinate of an exponent by piecewise-linear
    interpolation of ``log2(exponent)`` between the levels' ``log2(exponents)`` and blends the
    bilinear lookups of the two levels around it, so it is continuous and differentiable in the
    exponent; exponents outside the ladder clamp to its ends.

    An exponent must be finite and ``> 0`` (concrete values are checked); under ``jit`` a traced
    exponent ``<= 0`` samples the blurriest level, like any below the ladder, and NaN gives NaN.
    """

    maps: tuple[AbstractEnvMap, ...]
    exponents: tuple[float, ...] = eqx.field(static=True)

    def __check_init__(self):
        if len(self.maps) != len(self.exponents) or not self.maps:
            raise ValueError("maps and exponents must be non-empty and of the same length")
        e = np.asarray(self.exponents, np.float64)
        if not np.all(np.isfinite(e)) or np.any(e <= 0) or np.any(np.diff(e) >= 0):
            raise ValueError(
                f"exponents must be finite, positive and decreasing; got {self.exponents}"
            )

    def _check(self, exponent) -> jax.Array:
        if not is_traced(exponent):
            a = np.asarray(exponent)
            if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
                raise ValueError(f"exponent must be real; got {exponent!r}")
            if a.size and not (np.all(np.isfinite(a)) and np.all(a > 0)):
                bad = a[~(np.isfinite(a) & (a > 0))].flat[0]
                raise ValueError(f"exponent must be finite and > 0; got {float(bad)!r}")
        return jnp.asarray(exponent, jnp.float32)

    def level_of(self, exponent) -> jax.Array:
        """The (fractional) level coordinate of ``exponent`` (in ``[0, levels - 1]``)."""
        return self._level(self._check(exponent))

    def _level(self, exponent: jax.Array) -> jax.Array:
        log_e = np.log2(np.asarray(self.exponents))[::-1]  # increasing, for interp
        levels = np.arange(len(self.exponents), dtype=np.float32)[::-1]
        e = np.asarray(self.exponents, np.float32)
        # Clamped before the log (so that <= 0 is the blurriest level under jit, not NaN).
        s = jnp.log2(_clamp(exponent, float(e.min()), float(e.max())))
        return jnp.interp(s, jnp.asarray(log_e, jnp.float32), jnp.asarray(levels))

    def sample(self, directions, exponent) -> jax.Array:
        """Prefiltered radiance in ``directions`` for ``exponent`` (scalar or per direction).

        A scalar exponent reads only the two levels around it (one ``lax.switch`` branch per
        pair of neighbouring levels, so a traced exponent costs two lookups, not one per
        level); per-direction exponents blend every level with its tent weight.  Checked on
        concrete values, then compiled once per shape (also when called eagerly)."""
        d = self.maps[0]._check_directions(directions)
        return _chain_sample(self, d, self._check(exponent))


@_programs.jit
def _chain_sample(chain: PrefilteredChain, directions, exponent) -> jax.Array:
    lam = chain._level(exponent)
    n = len(chain.maps)
    if n == 1:
        return chain.maps[0].sample(directions)
    if jnp.ndim(lam) == 0:
        lo = jnp.clip(jnp.floor(lam), 0, n - 2)
        t = lam - lo  # in [0, 1]: the weight of level lo + 1

        def pair(i):
            return lambda d: (chain.maps[i].sample(d), chain.maps[i + 1].sample(d))

        a, b = jax.lax.switch(lo.astype(jnp.int32), [pair(i) for i in range(n - 1)], directions)
        return (1 - t) * a + t * b
    lam = lam[..., None]
    out = 0.0
    for level, m in enumerate(chain.maps):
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
    method: str = "auto",
) -> PrefilteredChain:
    """A :class:`PrefilteredChain` of ``envmap``: level ``l`` at resolution ``N / 2^l`` with the
    exponents of :func:`gloss_exponents` (or ``exponents``, decreasing, each in
    ``(0, MAX_EXPONENT]``), each level by :func:`phong` with ``method``."""
    _check_map(envmap)
    _check_method(method)
    n = envmap.resolution[0]
    if exponents is None:
        exponents = gloss_exponents(levels, gloss_scale=gloss_scale, gloss_bias=gloss_bias, size=n)
    exponents = tuple(exponents)
    if not exponents or len(exponents) > _MAX_LEVELS:
        raise ValueError(f"exponents must hold 1 to {_MAX_LEVELS} values; got {len(exponents)}")
    for e in exponents:
        _check_exponent(e, "every exponent")
    exponents = tuple(float(e) for e in exponents)
    if any(b >= a for a, b in itertools.pairwise(exponents)):
        raise ValueError(f"exponents must be decreasing; got {exponents}")
    maps = []
    for level, e in enumerate(exponents):
        maps.append(phong(envmap, e, size=level_size(envmap, level), method=method))
    return PrefilteredChain(tuple(maps), exponents)
