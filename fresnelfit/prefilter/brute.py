"""The exact sums, by brute force: every texel for every lookup (differentiable in the map
and the exponent)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import _programs, sh
from ..envmap import AbstractEnvMap
from ._common import (
    _check_brute_memory,
    _check_exponent,
    _check_irradiance_method,
    _check_map,
    _chunked,
    _local_directions,
    _lookup_rows,
    _pairwise_sum,
    _sum_chunks,
    _texels,
    _traced_exponent,
    _unit_view,
)


def _log_cosines(q, chunks):
    """``(pos, log c, top)`` between one lookup direction ``q[3]`` (nearly unit) and the texel
    ``chunks`` of :func:`_sum_chunks`: ``pos`` marks the texels with ``c > 0`` (and weight),
    ``log c`` is 0 elsewhere (sanitised before the log so that values and gradients in the
    exponent stay finite where ``c <= 0``: the "double where"), ``top`` is the largest
    ``log c`` (0 when no texel is above the horizon).  ``x = 1 - c`` comes from the chord with
    the vectors' lengths divided out (see :func:`fresnelfit.prefilter._lobes._chord`)."""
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
    :func:`fresnelfit.prefilter._lobes._chord`), each chunk is summed on its own and the chunks in a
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
