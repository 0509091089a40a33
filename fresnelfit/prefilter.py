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

**Methods.**  ``method="brute"`` is the sum over every source texel for every target, chunked
so memory stays bounded.  ``method="fast"`` (the default for concrete exponents) computes the
same sum but skips texels whose weight is provably negligible (see :mod:`fresnelfit._lobes`).
Its guarantee, for every exponent ``0 < s <= 1e4`` and any non-negative map (even one whose
energy is a single bright texel): each value is within ``0.5e-5`` of the map's mean absolute
radiance plus ``0.5e-5`` of the value itself of the definition evaluated exactly (float64).
Half of that is the proved bound on the skipped texels, half is left to float32 rounding
(measured: at most ``1.6e-6`` of it on random HDR cubes, ``tests/test_prefilter_accuracy.py``).
Its cost falls like ``1 / s``; for ``s`` below about 8 nearly every texel is within reach and
it costs what brute force does.  Both are linear in the map (so differentiable in it);
``phong_at`` (always brute force) is also differentiable in the exponent, as is
:meth:`PrefilteredChain.sample`.

**Arguments.**  Exponents must be finite and in ``(0, MAX_EXPONENT]`` (``1e4``: the range the
guarantee and the tests cover; a lobe of ``s = 1e4`` is already only 0.6 degrees wide).
Directions may have any non-zero length (they are normalized; those within ``1e-6`` of unit
length are used as they are, since renormalizing in float32 would move them by ``~6e-8``, which
a large exponent amplifies).  Concrete invalid values raise ``ValueError``; under
``jit``/``vmap``/``grad`` they cannot be checked: a traced exponent is clamped to
``[0, MAX_EXPONENT]`` (NaN stays NaN), and a zero or non-finite traced direction gives NaN.
Requests whose working memory would exceed the machine's raise
:class:`~fresnelfit._validate.RequestTooLargeError` (a ``ValueError``) before allocating.

Irradiance comes by brute force or from spherical harmonics (:mod:`fresnelfit.sh`);
:func:`blinn_phong` is the view-dependent variant the lecture warns about.
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _lobes, _programs, sh
from ._phong_fast import _convention, _fast, _local_grid
from ._phong_fast import _phong_plan as _phong_plan  # the plan cache (tests, benchmarks)
from ._validate import check_directions, check_memory, is_traced
from .envmap import AbstractEnvMap

__all__ = [
    "MAX_EXPONENT",
    "PhongTable",
    "PrefilteredChain",
    "blinn_phong",
    "blinn_phong_at",
    "chain",
    "gloss_exponents",
    "irradiance",
    "irradiance_at",
    "phong",
    "phong_at",
    "phong_table",
]

#: The largest Phong exponent prefiltering accepts (the range its accuracy guarantee covers).
MAX_EXPONENT = _lobes.MAX_EXPONENT
_CHUNK = 256  # lookup directions per chunk at most: memory is chunk x texels floats
_PAIRS = 1 << 25  # ... and fewer for big maps: lookup-texel pairs per chunk
_SUM = 512  # texels per partial sum in the brute-force sums (float32 accumulation)
_MAX_LEVELS = 64  # a chain halves the resolution per level: no map has more levels


def _resolution_of(envmap, level: int = 0):
    """``envmap``'s level-0 size halved ``level`` times, as ``from_function`` takes it:
    ``(H, W)`` for a lat-long map, ``N`` for the others."""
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
    from .envmap._base import _rows_times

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


def _log_cosines(q, chunks):
    """``(pos, log c, top)`` between one lookup direction ``q[3]`` (nearly unit) and the texel
    ``chunks`` of :func:`_sum_chunks`: ``pos`` marks the texels with ``c > 0`` (and weight),
    ``log c`` is 0 elsewhere (sanitised before the log so that values and gradients in the
    exponent stay finite where ``c <= 0``: the "double where"), ``top`` is the largest
    ``log c`` (0 when no texel is above the horizon).  ``x = 1 - c`` comes from the chord with
    the vectors' lengths divided out (see :func:`fresnelfit._lobes._chord`)."""
    (dx, dy, dz, rd), omega, _ = chunks
    rq = 0.5 * jax.lax.rsqrt(jnp.sum(q * q))
    x = sum((q[j] - dj) ** 2 for j, dj in enumerate((dx, dy, dz))) * (rq * rd)  # [G, T]
    pos = (x < 1) & (omega > 0)
    logc = jnp.log1p(-jnp.where(pos, x, 0.0))
    top = jnp.max(jnp.where(pos, logc, -jnp.inf))
    return pos, logc, jnp.where(jnp.isfinite(top), top, 0.0)


def _phong_rows(q, chunks, exponent):
    """``P_s`` at one lookup direction ``q[3]`` (nearly unit) over the texel ``chunks`` of
    :func:`_sum_chunks`: the definition, in float32 with the accuracy of ``_lobes``.

    ``x = 1 - cos`` comes from the chord with the vectors' lengths divided out (see
    :func:`fresnelfit._lobes._chord`), each chunk is summed on its own and the chunks in a
    tree; ``w = Omega exp(s (log c - log c_max))`` (the shift cancels in the normalization and
    keeps huge exponents from underflowing)."""
    _, omega, radiance = chunks
    pos, logc, top = _log_cosines(q, chunks)
    w = jnp.where(pos, omega * jnp.exp(exponent * (jnp.where(pos, logc, top) - top)), 0.0)
    num = _pairwise_sum(jnp.einsum("gt,gtc->gc", w, radiance), axis=0)
    den = _pairwise_sum(jnp.sum(w, axis=1), axis=0)
    return num / jnp.where(den > 0, den, 1.0)


def phong_at(
    envmap: AbstractEnvMap,
    directions: Float[ArrayLike, "*batch 3"],
    exponent: Float[ArrayLike, ""],
) -> Float[Array, "*batch C"]:
    """The exact prefiltered value ``P_s(r)`` (module docstring) at lookup directions.

    A sum over every texel of the map, chunked; differentiable in the map's texels and in
    ``exponent``, a scalar in ``(0, MAX_EXPONENT]`` (traced: clamped to ``[0, MAX_EXPONENT]``).
    ``directions`` of any non-zero length (module docstring, "Arguments").
    """
    _check_map(envmap)
    _check_exponent(exponent)
    r = _lookup_rows(directions)
    shape = np.shape(directions)[:-1]
    local = _local_directions(envmap)
    rows = _check_brute_memory(
        r.shape[0], local.shape[0], envmap.channels, f"phong_at of {r.shape[0]} directions"
    )
    out = _brute_phong(envmap, local, r, exponent, rows, None)
    return out.reshape(*shape, envmap.channels)


@_programs.jit
def _brute_phong(envmap, local, r, exponent, rows: int, view):
    """:func:`phong_at` (``view`` None) or :func:`blinn_phong_at` (``view`` the unit view) of
    checked lookup rows ``r[N, 3]``: one compiled program per map structure and shape (the
    chunked sum, dispatched eagerly, would compile each of its operations on its own)."""
    d, omega, radiance = _texels(envmap, local)
    if view is not None:  # Blinn-Phong: the lobe is about the half vectors
        h = d + view
        norm = jnp.linalg.norm(h, axis=-1, keepdims=True)
        ok = norm[:, 0] > 1e-6
        d = jnp.where(ok[:, None], h / jnp.where(ok[:, None], norm, 1), d)
        omega = jnp.where(ok, omega, 0)
    chunks = _sum_chunks(d, omega, radiance)
    s = _traced_exponent(exponent)
    return _chunked(lambda q: _phong_rows(q, chunks, s), r, rows)


_OFF = -1e30  # a PhongTable's log cosine for a texel below the horizon (weight 0)
_MIN_TABLE_EXPONENT = 1e-6  # a PhongTable treats smaller exponents as this (see _table_sums)


class PhongTable(eqx.Module):
    """:func:`phong_at` at fixed lookup directions, for any exponent (:func:`phong_table`).

    Fitting an exponent to images of known geometry looks up the same reflection directions
    at every iteration; the table holds what does not depend on the exponent, the log cosines
    between each lookup direction and each texel (less their row's largest, the shift
    :func:`phong_at` also makes), so ``table(s)`` costs one ``exp`` per pair instead of a dot
    product, a log and an exp, and its derivative in ``s`` comes from the same pass (a custom
    JVP: a Jacobian column costs a few operations per lookup, not a second sum).  Values equal
    :func:`phong_at` ``(map, directions, s)`` to float32 rounding (exponents below ``1e-6``
    are taken as ``1e-6``).  Differentiable in the exponent only (the map and the directions
    are fixed when the table is made).

    ``shape``: the lookup directions' batch shape; ``table(s)`` is ``[*shape, C]``.
    """

    logc: Float[Array, "N T"]
    omega: Float[Array, " T"]
    radiance: Float[Array, "T C"]
    shape: tuple[int, ...] = eqx.field(static=True)

    def __call__(self, exponent: Float[ArrayLike, ""]) -> Float[Array, "*shape C"]:
        _check_exponent(exponent)
        fixed = jax.lax.stop_gradient((self.logc, self.omega, self.radiance))
        out = _table_values(*fixed, _traced_exponent(exponent))
        return out.reshape(*self.shape, self.radiance.shape[-1])


def _table_sums(logc, omega, radiance1, s, times_log: bool = False):
    """``[sum_j w_j L_j, sum_j w_j]`` per row (``radiance1`` is ``[L, 1]``), or with
    ``w_j log c_j`` for ``times_log``.  Written as a broadcast product reduced over the texels,
    which XLA's CPU backend fuses into one vectorized loop (a ``w @ L`` matmul materializes
    ``w`` and is 4x slower here)."""
    # Texels below the horizon hold log c = _OFF: exp(s _OFF) is exactly 0 for s >= 1e-6, and
    # so is w log c (no select: a mask makes XLA's CPU loop 5x slower here).
    s = jnp.maximum(s, _MIN_TABLE_EXPONENT)
    w = omega * jnp.exp(s * logc)  # [N, T]
    if times_log:
        w = w * logc
    return jnp.sum(w[:, :, None] * radiance1[None], axis=1)  # [N, C + 1]


def _with_ones(radiance):
    return jnp.concatenate([radiance, jnp.ones_like(radiance[:, :1])], axis=1)


def _ratio(sums):
    den = sums[:, -1:]
    den = jnp.where(den > 0, den, 1.0)
    return sums[:, :-1] / den, den


@jax.custom_jvp
def _table_values(logc, omega, radiance, s):
    return _ratio(_table_sums(logc, omega, _with_ones(radiance), s))[0]


@_table_values.defjvp
def _table_values_jvp(primals, tangents):
    # d/ds (sum w L / sum w) = (sum w ell L - P sum w ell) / sum w, with w' = w ell; the
    # table's arrays enter stop_gradient-ed (PhongTable.__call__), so only s has a tangent.
    logc, omega, radiance, s = primals
    radiance1 = _with_ones(radiance)
    p, den = _ratio(_table_sums(logc, omega, radiance1, s))
    # The barrier keeps XLA from fusing the two reductions into one multi-output loop,
    # which its CPU backend runs 20x slower than the two apart (measured: 410 ms vs 21 ms
    # for 11k x 1536 pairs).
    p, logc, omega, radiance1, s = jax.lax.optimization_barrier((p, logc, omega, radiance1, s))
    d = _table_sums(logc, omega, radiance1, s, times_log=True)
    dp = (d[:, :-1] - p * d[:, -1:]) / den
    return p, dp * tangents[3]


def phong_table(envmap: AbstractEnvMap, directions: Float[ArrayLike, "*batch 3"]) -> PhongTable:
    """The :class:`PhongTable` of ``envmap`` at the lookup ``directions`` (as
    :func:`phong_at` takes them).  It holds ``4 N T`` bytes for ``N`` directions and ``T``
    texels; larger than the machine's memory raises
    :class:`~fresnelfit._validate.RequestTooLargeError` before allocating."""
    _check_map(envmap)
    r = _lookup_rows(directions)
    shape = tuple(np.shape(directions)[:-1])
    d, omega, radiance = _texels_jit(envmap, _local_directions(envmap))
    n, t = r.shape[0], d.shape[0]
    rows = _check_brute_memory(n, t, envmap.channels, f"phong_table of {n} directions")
    check_memory(4.0 * n * t * 2, f"phong_table of {n} directions x {t} texels")
    return PhongTable(_table_logc(r, d, omega, rows), omega, radiance, shape)


@_programs.jit
def _table_logc(r, d, omega, rows):
    chunks = _sum_chunks(d, omega, jnp.zeros((d.shape[0], 1), omega.dtype))
    t = d.shape[0]

    def row(q):
        pos, logc, top = _log_cosines(q, chunks)
        return jnp.where(pos, logc - top, _OFF).reshape(-1)[:t]  # the padding dropped

    return _chunked(row, r, rows)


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


def phong(
    envmap: AbstractEnvMap, exponent, *, resolution=None, method: str = "auto"
) -> AbstractEnvMap:
    """A map of the same kind whose texels are the prefiltered values ``P_s`` (module
    docstring) at their directions.

    ``exponent`` in ``(0, MAX_EXPONENT]``.  ``resolution`` as for
    :func:`fresnelfit.envmap.from_function` (default: the source's).  ``method``: ``"fast"``
    (the guarantee of the module docstring; needs a concrete exponent), ``"brute"``, or
    ``"auto"`` (fast unless the exponent is traced).
    """
    _check_map(envmap)
    s = _concrete_exponent(exponent, method)
    res = _resolution_of(envmap) if resolution is None else resolution
    if s is not None:
        return _fast(envmap, s, res)
    from .envmap import from_function

    return from_function(
        envmap,
        jax.tree_util.Partial(phong_at, envmap, exponent=exponent),
        res,
        rotation=envmap.rotation,
    )


def _unit_view(view):
    v = np.asarray(view, np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise ValueError(f"view must be a finite, non-zero 3-vector; got {view!r}")
    return v / np.linalg.norm(v)


def blinn_phong_at(
    envmap: AbstractEnvMap,
    normals: Float[ArrayLike, "*batch 3"],
    exponent: Float[ArrayLike, ""],
    view: Float[ArrayLike, " 3"],
) -> Float[Array, "*batch C"]:
    """Blinn-Phong prefiltered radiance for one fixed ``view`` direction, at surface normals.

    ``B(n) = sum_i Omega_i L_i max(0, n . h_i)^s / sum_i Omega_i max(0, n . h_i)^s`` with the
    half vectors ``h_i = normalize(v + d_i)``, ``v`` the unit direction from the surface
    towards the viewer (world space).  This is the lecture's caveat made concrete: the lobe
    depends on ``v``, so a map of ``B`` is valid only for that one view direction.  Brute
    force; differentiable in the map and the exponent.
    """
    _check_map(envmap)
    _check_exponent(exponent)
    v = jnp.asarray(_unit_view(view), jnp.float32)
    n = _lookup_rows(normals, "normals")
    shape = np.shape(normals)[:-1]
    local = _local_directions(envmap)
    rows = _check_brute_memory(
        n.shape[0], local.shape[0], envmap.channels, f"blinn_phong_at of {n.shape[0]} normals"
    )
    out = _brute_phong(envmap, local, n, exponent, rows, v)
    return out.reshape(*shape, envmap.channels)


def blinn_phong(
    envmap: AbstractEnvMap, exponent, view, *, resolution=None, method: str = "auto"
) -> AbstractEnvMap:
    """A map of :func:`blinn_phong_at` indexed by the surface normal, for one fixed ``view``
    (valid only for that view: see :func:`blinn_phong_at`).  ``method`` as for
    :func:`phong` (the fast method also needs a concrete map rotation)."""
    _check_map(envmap)
    v = _unit_view(view)
    s = _concrete_exponent(exponent, method)
    res = _resolution_of(envmap) if resolution is None else resolution
    if s is not None and not is_traced(envmap.rotation):
        v_map = np.asarray(envmap.rotation, np.float64).T @ v
        return _fast(envmap, s, res, view=tuple(float(x) for x in v_map))
    from .envmap import from_function

    fn = jax.tree_util.Partial(blinn_phong_at, envmap, exponent=exponent, view=v)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


def _irradiance_rows(q, d, omega, radiance):
    return (jnp.maximum(q @ d.T, 0.0) * omega) @ radiance


@_programs.jit
def _brute_irradiance(envmap, local, n, rows: int):
    d, omega, radiance = _texels(envmap, local)
    return _chunked(lambda q: _irradiance_rows(q, d, omega, radiance), n, rows)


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
    _check_irradiance_method(method, bands)
    n = _lookup_rows(normals, "normals")
    shape = np.shape(normals)[:-1]
    if method == "brute":
        local = _local_directions(envmap)
        rows = _check_brute_memory(
            n.shape[0], local.shape[0], envmap.channels, f"irradiance_at of {n.shape[0]} normals"
        )
        return _brute_irradiance(envmap, local, n, rows).reshape(*shape, envmap.channels)
    coeffs = sh.irradiance_coefficients(sh.project(envmap, bands))
    return sh.evaluate(coeffs, n).reshape(*shape, envmap.channels)


def _check_irradiance_method(method, bands) -> None:
    if method not in ("sh", "brute"):
        raise ValueError(f"method must be 'sh' or 'brute'; got {method!r}")
    if method == "sh":
        sh.num_coefficients(bands)  # validates bands


def irradiance(envmap: AbstractEnvMap, *, method: str = "sh", bands: int = 2, resolution=None):
    """An irradiance map of the same kind (each texel: :func:`irradiance_at` its direction)."""
    from .envmap import from_function

    _check_map(envmap)
    _check_irradiance_method(method, bands)
    res = _resolution_of(envmap) if resolution is None else resolution
    if method == "sh":
        # Project once (not once per chunk of texels inside the tabulation).
        coeffs = sh.irradiance_coefficients(sh.project(envmap, bands))
        fn = jax.tree_util.Partial(sh.evaluate, coeffs)
    else:
        fn = jax.tree_util.Partial(irradiance_at, envmap, method=method, bands=bands)
    return from_function(envmap, fn, res, rotation=envmap.rotation)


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
        maps.append(phong(envmap, e, resolution=_resolution_of(envmap, level), method=method))
    return PrefilteredChain(tuple(maps), exponents)
