"""What the prefilters share: argument checks, the texels of a map, chunked sums."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import _programs, sh
from .._validate import check_directions, check_memory, is_traced
from ..envmap import AbstractEnvMap
from ..envmap._base import _rows_times
from . import _lobes
from ._fast import _convention, _local_grid

#: The largest Phong exponent prefiltering accepts (the range its accuracy guarantee covers).
MAX_EXPONENT = _lobes.MAX_EXPONENT
_CHUNK = 256  # lookup directions per chunk at most: memory is chunk x texels floats
_PAIRS = 1 << 25  # ... and fewer for big maps: lookup-texel pairs per chunk
_SUM = 512  # texels per partial sum in the brute-force sums (float32 accumulation)
_MAX_LEVELS = 64  # a chain halves the resolution per level: no map has more levels


def level_size(envmap, level: int = 0):
    """``envmap``'s level-0 size halved ``level`` times (a chain's level ``level``), as
    :func:`fresnelfit.envmap.from_function` takes it: ``(H, W)`` for a lat-long map, ``N``
    for the others."""
    h, w = (max(1, n >> level) for n in envmap.resolution)
    return (h, w) if envmap.kind == "latlong" else h


def _check_map(envmap) -> None:
    if not isinstance(envmap, AbstractEnvMap):
        raise TypeError(f"envmap must be an environment map; got {type(envmap).__name__}")


def _check_exponent(exponent, name: str = "exponent") -> None:
    """Raise unless a concrete ``exponent`` is a finite scalar in ``(0, MAX_EXPONENT]``."""
    if is_traced(exponent):
        if jnp.ndim(exponent) != 0:
            raise ValueError(f"{name} must be a scalar; got shape {jnp.shape(exponent)}")
        return
    a = np.asarray(exponent)
    if a.ndim != 0 or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise ValueError(f"{name} must be a real scalar; got {exponent!r}")
    s = float(a)
    if not (math.isfinite(s) and s > 0):
        raise ValueError(f"{name} must be finite and > 0; got {exponent!r}")
    if s > MAX_EXPONENT:
        raise ValueError(
            f"{name} must be <= {MAX_EXPONENT:g}; got {exponent!r} (the accuracy guarantee "
            f"and the tests cover 0 < s <= {MAX_EXPONENT:g}; a lobe of s = {MAX_EXPONENT:g} is "
            "0.6 degrees wide, below a texel of most maps)"
        )


def _clamp(x: jax.Array, lo: float, hi: float) -> jax.Array:
    """``x`` clamped to ``[lo, hi]`` with derivative 1 up to and at the ends (``jnp.clip``
    halves it there) and 0 beyond; NaN stays NaN."""
    return jnp.where(x < lo, lo, jnp.where(x > hi, hi, x))


def _traced_exponent(exponent) -> jax.Array:
    """The exponent as float32; a traced one clamped to ``[0, MAX_EXPONENT]`` (NaN stays)."""
    return _clamp(jnp.asarray(exponent, jnp.float32), 0.0, MAX_EXPONENT)


def _local_directions(envmap) -> np.ndarray:
    """The map's texel directions in its own frame, from the cached grid: the same float32
    vectors as the fast method's, whichever trace uses them (``texel_directions()`` compiled
    in another context may round some differently in the last bit, which a large exponent
    amplifies).  Passed to the compiled sums as an argument (a constant would be folded into
    every program)."""
    return _local_grid(type(envmap), tuple(envmap.resolution), _convention(envmap))[1]


def _texels(envmap, local):
    """The map's texels as flat arrays: directions ``[T, 3]`` (``local``, from
    :func:`_local_directions`, turned by the map's rotation), solid angles ``[T]`` and
    radiance ``[T, C]``, without texels outside its domain."""

    d = _rows_times(jnp.asarray(local), jnp.asarray(envmap.rotation, jnp.float32).T)
    omega = envmap.solid_angles().reshape(-1)
    radiance = envmap.levels[0].reshape(-1, envmap.channels)
    # Texels outside a disk domain carry no radiance (static mask from the NumPy solid angles,
    # so this also works under jit).
    keep = envmap._solid_angles(*envmap.resolution).reshape(-1) > 0
    if not keep.all():
        d, omega, radiance = d[keep], omega[keep], radiance[keep]
    return d, omega, radiance


#: :func:`_texels` as one compiled program (for :func:`phong_table`, which keeps them).
_texels_jit = _programs.jit(_texels)


def _sum_chunks(d, omega, radiance):
    """The texels padded to ``G x _SUM`` and split into chunks: directions as four ``[G, T]``
    arrays ``(x, y, z, 1 / |d|)`` (separate buffers: XLA's CPU loops are much slower with
    broadcast slices of one array), ``omega [G, T]`` (0 on padding) and ``radiance [G, T, C]``."""
    n = d.shape[0]
    g = max(1, -(-n // _SUM))
    t = n if g == 1 else _SUM
    pad = g * t - n
    d = jnp.concatenate([d, jnp.tile(jnp.asarray([[0.0, 0.0, 1.0]], d.dtype), (pad, 1))])
    omega = jnp.concatenate([omega, jnp.zeros((pad,), omega.dtype)])
    radiance = jnp.concatenate([radiance, jnp.zeros((pad, radiance.shape[1]), radiance.dtype)])
    rd = jax.lax.rsqrt(jnp.sum(d * d, axis=1))
    comps = tuple(c.reshape(g, t) for c in (d[:, 0], d[:, 1], d[:, 2], rd))
    return comps, omega.reshape(g, t), radiance.reshape(g, t, -1)


def _lookup_rows(directions, name: str = "directions") -> jax.Array:
    """Lookup directions as ``[N, 3]`` float32 (after :func:`check_directions`): vectors within
    ``1e-6`` of unit length as they are, others normalized (module docstring)."""
    check_directions(directions, name)
    q = jnp.asarray(directions, dtype=jnp.float32).reshape(-1, 3)
    n2 = jnp.sum(q * q, axis=-1, keepdims=True)
    return jnp.where(jnp.abs(n2 - 1) < 1e-6, q, q * jax.lax.rsqrt(n2))


def _rows_per_chunk(texels: int) -> int:
    return int(min(_CHUNK, max(8, _PAIRS // max(1, texels))))


def _check_brute_memory(lookups: int, texels: int, channels: int, what: str) -> int:
    """Refuse a brute-force sum whose working set cannot fit; the lookups per chunk."""
    rows = _rows_per_chunk(texels)
    # x, log c, w and a temporary per lookup-texel pair (float32) in a chunk, plus the results.
    nbytes = 4 * (4 * min(rows, lookups) * texels + lookups * (channels + 4))
    check_memory(nbytes, what, hint="use fewer lookup directions or a smaller map")
    return rows


def _chunked(fn, q: jax.Array, rows: int = _CHUNK) -> jax.Array:
    """``fn`` (of one direction) over the rows of ``q[N, 3]``, ``rows`` at a time (vectorized
    within a chunk, bounded memory)."""
    return jax.lax.map(fn, q, batch_size=rows) if q.shape[0] > rows else jax.vmap(fn)(q)


def _pairwise_sum(parts: jax.Array, axis: int) -> jax.Array:
    """Sum over ``axis`` as a balanced tree (float32 rounding grows with log of its length)."""
    parts = jnp.moveaxis(parts, axis, 0)
    while parts.shape[0] > 1:
        if parts.shape[0] % 2:
            parts = jnp.concatenate([parts, jnp.zeros_like(parts[:1])])
        parts = parts[0::2] + parts[1::2]
    return parts[0]


_METHODS = ("auto", "fast", "brute")


def _check_method(method: str) -> None:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}; got {method!r}")


def _concrete_exponent(exponent, method: str):
    """The exponent as a float for the fast method, or ``None`` for brute force."""
    _check_method(method)
    _check_exponent(exponent)
    if method == "brute":
        return None
    if is_traced(exponent):
        if method == "fast":
            raise ValueError(
                "method='fast' needs a concrete scalar exponent (its texel lists depend on it); "
                "use method='brute' (or 'auto') for a traced exponent, or phong_at"
            )
        return None
    return float(exponent)


def _unit_view(view):
    v = np.asarray(view, np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise ValueError(f"view must be a finite, non-zero 3-vector; got {view!r}")
    return v / np.linalg.norm(v)


def _check_irradiance_method(method, bands) -> None:
    if method not in ("sh", "brute"):
        raise ValueError(f"method must be 'sh' or 'brute'; got {method!r}")
    if method == "sh":
        sh.num_coefficients(bands)  # validates bands
