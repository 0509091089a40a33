"""The exact Phong sum tabulated at fixed directions for every exponent (:class:`PhongTable`)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import _programs
from .._validate import check_memory
from ..envmap import AbstractEnvMap
from ._common import (
    _check_brute_memory,
    _check_exponent,
    _check_map,
    _chunked,
    _local_directions,
    _lookup_rows,
    _sum_chunks,
    _texels_jit,
    _traced_exponent,
)
from .brute import _log_cosines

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
