"""The float64 sums a :class:`~fresnelfit.prefilter.SpectralTable` is made of
(:mod:`fresnelfit.prefilter.spectral`, "Directions" and "Rounding"): the SH coefficients of
the map's point measures (a lat-long map's by its rows, others texel by texel) and, at each
lookup direction, the per-band sums ``a_l(r) = sum_m mu_lm Y_lm(r)``, in cache-sized chunks
shared by one thread per core."""

from __future__ import annotations

import concurrent.futures
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from .. import _programs, sh

_CHUNK_PAIRS = 1 << 23  # (direction or texel) x coefficient pairs per chunk of the float64 sums


def _latlong_rows(local: np.ndarray, layers: int, h: int, w: int):
    """``(perm, z, phi)`` when a single-layer grid's rows share a coordinate (the polar one):
    ``perm`` the axis order that makes it the third, ``z [h]`` its value per row (the mean
    of the row's float32 directions), ``phi [h, w]`` the azimuths; else None."""
    if layers != 1:
        return None
    d = local.reshape(h, w, 3).astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    for axis in range(3):
        spread = np.ptp(d[..., axis], axis=1).max()
        if spread <= 1e-6:
            perm = [a for a in range(3) if a != axis] + [axis]
            # (an odd permutation is a reflection: harmless, the kernel is zonal)
            dp = d[..., perm]
            return perm, dp[..., 2].mean(axis=1), np.arctan2(dp[..., 1], dp[..., 0])
    return None


def _real_basis64(dirs: np.ndarray, bands: int) -> np.ndarray:
    """The real SH basis of :mod:`fresnelfit.sh` in float64 at unit ``dirs [n, 3]``."""
    with jax.enable_x64(True):
        return np.asarray(_basis64(jnp.asarray(dirs, jnp.float64), bands))


@_programs.jit
def _basis64(d, bands: int):
    return sh._basis(d, bands)


@_programs.jit
def _ring_sums(phi, weights, bands: int):
    """``sum_j w_rj cos(m phi_rj)`` and ``sin`` for every row ``r`` and ``m = 0..bands``:
    ``[h, L + 1, J]`` each (float64; ``cos, sin (m phi)`` by turning ``e^(i phi)`` m times,
    whose rounding, ``m`` float64 roundings, is far below float32's)."""
    c1, s1 = jnp.cos(phi), jnp.sin(phi)

    def turn(carry, _):
        c, s = carry
        sums = (jnp.einsum("hw,hwj->hj", c, weights), jnp.einsum("hw,hwj->hj", s, weights))
        return (c * c1 - s * s1, s * c1 + c * s1), sums

    start = (jnp.ones_like(phi), jnp.zeros_like(phi))
    _, (cs, sn) = jax.lax.scan(turn, start, None, bands + 1)
    return jnp.moveaxis(cs, 0, 1), jnp.moveaxis(sn, 0, 1)


def _coefficients(envmap, local, weights: np.ndarray, bands: int, rows) -> np.ndarray:
    """``mu [K, J]`` of the point measures ``weights [T, J]`` at the map's texels ``local``
    (float64); ``rows`` is :func:`_latlong_rows` of the grid."""
    h, w = envmap.resolution
    k = (bands + 1) ** 2
    if rows is not None:
        _, z, phi = rows
        st = np.sqrt(np.maximum(0.0, 1 - z * z))
        # The basis at azimuth 0 holds sqrt(2) N_l^|m| sin^|m| for m >= 0 (0 for m < 0); each
        # row's azimuth sums give cos(m phi) for m >= 0 and sin(|m| phi) for m < 0.
        legendre = _real_basis64(np.stack([st, np.zeros_like(z), z], axis=-1), bands)  # [h, K]
        with jax.enable_x64(True):
            cs, sn = (np.asarray(x) for x in _ring_sums(phi, weights.reshape(h, w, -1), bands))
        out = np.zeros((k, weights.shape[1]))
        l_of = np.arange(bands + 1)
        for order in range(bands + 1):  # mu_(l, +-order) for l = order..L: two small products
            ls = l_of[order:]
            col = legendre[:, ls * (ls + 1) + order]  # [h, L - order + 1]
            out[ls * (ls + 1) + order] = col.T @ cs[:, order]
            if order:
                out[ls * (ls + 1) - order] = col.T @ sn[:, order]
        return out
    d = local.astype(np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    keep = np.asarray(envmap._solid_angles(h, w)).reshape(-1) > 0  # a disk's inside
    d, weights = d[keep], weights[keep]
    out = np.zeros((k, weights.shape[1]))
    step = max(64, _CHUNK_PAIRS // k)
    for i in range(0, d.shape[0], step):
        out += _real_basis64(d[i : i + step], bands).T @ weights[i : i + step]
    return out


def _band_sums(r: np.ndarray, mu: np.ndarray, bands: int) -> np.ndarray:
    """``a_l(r_n) = sum_m mu_lm Y_lm(r_n)``: ``[N, J, L + 1]`` float32 (float64 sums), in
    chunks of :func:`_chunk` directions shared between :func:`_workers` threads."""
    n = r.shape[0]
    flat_l = np.repeat(np.arange(bands + 1), 2 * np.arange(bands + 1) + 1)
    flat_m = np.concatenate([np.arange(-b, b + 1) for b in range(bands + 1)])
    # mu by (l, |m|) for the cos and sin parts, with the basis's sqrt(2) for m != 0.
    mu_c = np.zeros((bands + 1, bands + 1, mu.shape[1]))
    mu_s = np.zeros_like(mu_c)
    pos = flat_m >= 0
    factor = np.where(flat_m[pos] == 0, 1.0, math.sqrt(2))[:, None]
    mu_c[flat_l[pos], flat_m[pos]] = mu[pos] * factor
    neg = flat_m < 0
    mu_s[flat_l[neg], -flat_m[neg]] = mu[neg] * math.sqrt(2)
    if n == 0:
        return np.zeros((0, mu.shape[1], bands + 1), np.float32)
    step = _chunk(bands)  # (the shape _warm_band_sums compiles for)
    pad = np.concatenate([r, np.tile(r[:1], (-n % step, 1))])  # one shape: one compilation
    out = np.empty((pad.shape[0], mu.shape[1], bands + 1), np.float32)
    with jax.enable_x64(True):
        mc, ms = jnp.asarray(mu_c), jnp.asarray(mu_s)

        def one(i):
            with jax.enable_x64(True):  # (the flag is per thread)
                out[i : i + step] = np.asarray(_band_sums64(jnp.asarray(pad[i : i + step]), mc, ms))

        starts = range(0, pad.shape[0], step)
        one(starts[0])  # compiled once, before the threads share it
        with concurrent.futures.ThreadPoolExecutor(_workers()) as pool:
            list(pool.map(one, starts[1:]))
    return out[:n]


def _chunk(bands: int) -> int:
    """Directions per call of :func:`_band_sums64`: its ``[n, L + 1]`` float64 working arrays
    about 1 MiB each (cache-sized: larger chunks run 2 to 3 times slower on CPUs)."""
    return int(np.clip((1 << 17) // (bands + 1) // 64 * 64, 64, 4096))


def _workers() -> int:
    """Threads for the chunks (each chunk's program runs on one core)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


#: Bands per block of :func:`_band_sums64`'s recurrence.
_BLOCK = 32


@_programs.jit
def _band_sums64(d, mu_c, mu_s):
    """:func:`_band_sums` of one chunk in float64: :mod:`fresnelfit.sh`'s recurrence in
    ``l`` for every order at once, each band's sum over ``m`` taken as it is made (two
    ``[n, M] x [M, J]`` products), so the ``[n, (L + 1)^2]`` basis is never held.  The bands
    go in blocks of :data:`_BLOCK`, each over the orders ``m`` its bands have (``M`` = the
    block's last band + 1): half the work of carrying all ``L + 1`` orders throughout."""
    bands = mu_c.shape[0] - 1
    a, b, n_mm, *_ = (np.asarray(t) for t in sh._recurrence(bands))
    x, y, z = d[:, 0], d[:, 1], d[:, 2]

    def power(carry, _):  # Re, Im of (x + i y)^m
        c, s = carry
        return (x * c - y * s, x * s + y * c), (c, s)

    _, (cs, sn) = jax.lax.scan(power, (jnp.ones_like(x), jnp.zeros_like(x)), None, bands + 1)
    cs, sn = cs.T, sn.T  # [n, L + 1]
    prev2 = prev = jnp.zeros((d.shape[0], 0), d.dtype)
    sums = []
    for first in range(0, bands + 1, _BLOCK):
        end = min(bands + 1, first + _BLOCK)  # bands first..end-1 have orders 0..end-1
        # (orders the previous block did not carry start at 0: N_l^m = 0 for l < m)
        prev2, prev = (jnp.pad(p, ((0, 0), (0, end - p.shape[1]))) for p in (prev2, prev))
        orders, start = jnp.arange(end), jnp.asarray(n_mm[:end])
        c_m, s_m = cs[:, :end], sn[:, :end]

        def band(carry, xs, orders=orders, start=start, c_m=c_m, s_m=s_m):
            p2, p1 = carry
            a_l, b_l, l, mc, ms = xs  # noqa: E741
            cur = a_l * (z[:, None] * p1 - b_l * p2)
            cur = jnp.where(orders < l, cur, jnp.where(orders == l, start, 0.0))
            return (p1, cur), (cur * c_m) @ mc + (cur * s_m) @ ms

        xs = (
            jnp.asarray(a[first:end, :end]),
            jnp.asarray(b[first:end, :end]),
            jnp.arange(first, end),
            mu_c[first:end, :end],
            mu_s[first:end, :end],
        )
        (prev2, prev), block = jax.lax.scan(band, (prev2, prev), xs)  # [bands, n, J]
        sums.append(block)
    return jnp.transpose(jnp.concatenate(sums), (1, 2, 0))


def _warm_band_sums(bands: int, channels: int) -> None:
    """Compile :func:`_band_sums64` for ``bands`` (the chunk :func:`_band_sums` calls it on)."""
    with jax.enable_x64(True):
        mu = jnp.zeros((bands + 1, bands + 1, channels + 1))
        _band_sums64.warm(jnp.zeros((_chunk(bands), 3)), mu, mu)
