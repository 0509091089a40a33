r"""Truncated lobe sums: the fast, exact engine behind :mod:`fresnelfit.prefilter`.

For target directions ``q_t`` and source texels (directions ``d_i``, solid angles ``Omega_i``,
values ``L_i``) it computes the discretely normalized lobe average

    ``P(q_t) = sum_i Omega_i L_i max(0, q_t . d_i)^s / sum_i Omega_i max(0, q_t . d_i)^s``

exactly as the brute-force sum does, but visiting only the source texels whose weight can
matter.  The truncation is a bound, not a heuristic: a texel is skipped only where its weight
is below ``exp(-lambda_t)`` of target ``t``'s largest weight, with ``lambda_t`` chosen so that
everything skipped, even if all the map's energy sat there, changes ``P`` by at most ``tol``
times the map's mean absolute value (plus ``tol`` relative).  The denominator in that bound is
a lower bound summed over the target's nearest source texels, so the bound holds whether or
not the lobe is resolved by the texel grid.

The work is organised like a tiled renderer:

* *plan* (NumPy, once per geometry and exponent, cached): targets are grouped into small
  tiles of neighbouring texels and sources into tiles of their grid; each target tile gets the
  list of source tiles within reach of any of its lobes (bounding caps on the sphere, found
  with a KD-tree), and tiles with lists of similar length share a padded bucket;
* *sums* (JAX, one jit per plan): for each target tile, gather its source tiles and compute
  the weights ``w`` and ``w @ [Omega L, Omega]`` as one dense block.

The weights avoid ``exp``/``log`` where they can (see :func:`_mode`): ``c^n`` by repeated
squaring, times a fitted polynomial in ``1 - c`` for a fractional part of ``s``.  For large
exponents ``1 - c`` comes from the chord ``|q - d|^2 / 2`` (``1 - q . d`` in float32 loses the
digits a large exponent amplifies) and the first squarings run on the complement
``1 - c^(2^k)``, so float32 rounding is amplified at most 16-fold.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Plan", "lobe_sums", "make_plan", "tile_grid"]

#: Truncation tolerance: skipped texels change a value by at most this fraction of the map's
#: mean absolute value (and this fraction of the value itself).
TOL = 0.5e-5
_NEAREST = 8  # source texels whose weights bound each target's normalization from below
_MAX_BUCKETS = 3
_CHORD_ABOVE = 2500.0  # above this exponent, 1 - cos comes from the chord (see _mode)


def tile_grid(layers: int, height: int, width: int, tile: int) -> np.ndarray:
    """Flat texel indices of ``[layers, height, width]`` grouped into ``tile x tile`` blocks.

    Returns ``[n_tiles, tile * tile]`` int64, ``-1`` where a block overhangs the grid edge.
    """
    th, tw = -(-height // tile), -(-width // tile)
    idx = np.full((layers, th * tile, tw * tile), -1, np.int64)
    idx[:, :height, :width] = np.arange(layers * height * width).reshape(layers, height, width)
    idx = idx.reshape(layers, th, tile, tw, tile).transpose(0, 1, 3, 2, 4)
    return idx.reshape(layers * th * tw, tile * tile)


@dataclasses.dataclass(frozen=True, eq=False)
class Bucket:
    targets: np.ndarray  # [nA, M] int32 flat target indices (n_targets = padding)
    q: np.ndarray  # [nA, M, 3] float32 target directions
    shift: np.ndarray  # [nA, M] float32: s log c of each target's nearest source (or exp(-it))
    lists: np.ndarray  # [nA, K] int32 source-tile ids (the last tile is empty padding)


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """Static geometry of one prefiltering job (see the module docstring)."""

    n_sources: int
    n_targets: int
    exponent: float
    src_tiles: np.ndarray  # [nB + 1, b*b] int32 flat source indices (n_sources = padding)
    tile_dirs: np.ndarray  # [nB + 1, b*b, 3] float32 their directions (padding: 0)
    buckets: tuple[Bucket, ...]
    mode: tuple  # how _block computes weights (static)
    pairs: int  # target-source pairs evaluated, padding included
    exact_pairs: int  # about how many pairs per-target caps alone would need

    @functools.cached_property
    def device_arrays(self):
        """The plan's arrays on the device (made once): source-tile directions, source-tile
        indices and per bucket ``(q, shift, lists, targets)``.  Made eagerly even when first
        asked for inside a caller's trace (the plan outlives it)."""
        with jax.ensure_compile_time_eval():
            return self._device_arrays()

    def _device_arrays(self):
        return (
            jnp.asarray(self.tile_dirs),
            jnp.asarray(self.src_tiles),
            tuple(
                tuple(jnp.asarray(a) for a in (b.q, b.shift, b.lists, b.targets))
                for b in self.buckets
            ),
        )

    @property
    def pairs_brute(self) -> int:
        return self.n_sources * self.n_targets


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between unit vectors (rows), stable for small angles."""
    return 2 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=-1) / 2, 0, 1))


def _tile_caps(dirs: np.ndarray, tiles: np.ndarray):
    """Centre (unit) and angular radius of each tile's directions (``-1`` entries ignored)."""
    valid = tiles >= 0
    d = dirs[np.where(valid, tiles, 0)] * valid[..., None]
    centre = d.sum(axis=1)
    centre /= np.maximum(np.linalg.norm(centre, axis=-1, keepdims=True), 1e-300)
    radius = np.where(valid, _angles(d, centre[:, None, :]), 0).max(axis=1)
    return centre, radius


def _fit(fn, x_max: float, tol: float, weight=None, max_degree: int = 16):
    """Monomial coefficients (``c0 + c1 x + ...``) of a polynomial ``p`` matching ``fn`` on
    ``[0, x_max]`` (fitted in float64), or ``None`` if no degree up to ``max_degree`` does.

    Without ``weight``: relative error ``|p / fn - 1| <= tol``.  With ``weight`` (the factor
    that multiplies ``p`` in use, e.g. ``c^n``): ``|weight (p - fn)| <= tol * 1e-2`` absolute,
    and relative error ``<= tol`` where ``weight fn >= 1e-4``.
    """
    k = np.arange(128)
    nodes = x_max * (1 - np.cos((k + 0.5) * np.pi / 128)) / 2
    grid = np.linspace(0, x_max, 4001)
    f_nodes, f_grid = fn(nodes), fn(grid)
    w_nodes = np.ones_like(nodes) if weight is None else weight(nodes)
    for degree in range(max_degree + 1):
        coef = np.polynomial.polynomial.polyfit(nodes, f_nodes, degree, w=w_nodes)
        p = np.polynomial.polynomial.polyval(grid, coef)
        rel = np.abs(p / f_grid - 1)
        if weight is None:
            ok = rel.max() <= tol
        else:
            wt = weight(grid)
            big = wt * f_grid >= 1e-4
            ok = np.max(np.abs(wt * (p - f_grid))) <= tol * 1e-2 and rel[big].max() <= tol
        if ok:
            return tuple(float(c) for c in coef)
    return None


def _neg_log1m_over_x(x):
    """``-log(1 - x) / x`` (1 at 0)."""
    safe = np.where((x > 0) & (x < 1), x, 0.5)
    return np.where(x > 0, -np.log1p(-safe) / safe, 1.0)


def _mode(s: float, x_max: float, max_shift: float) -> tuple:
    """How :func:`_block` computes a plan's weights; ``x_max`` = largest ``1 - c`` in a cap."""
    n, f = math.floor(s), s - math.floor(s)
    # c^n by squaring (times c^f as a polynomial in x = 1 - c).  Rounding c to float32 costs
    # a relative weight error near s * 6e-8, so above _CHORD_ABOVE x comes from the chord
    # and the first squarings run on the complement 1 - c^(2^k) (see _power), leaving at
    # most 16x amplification of float32 rounding.  c^s must stay far from float32 underflow
    # at each target's nearest source (shift = -s log c_near).
    if n >= 1 and max_shift < 40:
        coef = None
        if f > 0:
            coef = _fit(lambda x: (1 - x) ** f, x_max, 1e-7, weight=lambda x: (1 - x) ** n)
        if f == 0 or coef is not None:
            complement = max(0, n.bit_length() - 4) if s > _CHORD_ABOVE else 0
            return ("power", n, coef, complement)
    # Otherwise exp(s log c), log c = -x g(x) (g a polynomial, or log1p for wide caps).
    coef = _fit(_neg_log1m_over_x, x_max, 1e-7 / s) if x_max <= 0.5 else None
    return ("exp", coef, s > _CHORD_ABOVE, 0)


def _buckets_of(lengths: np.ndarray) -> list[np.ndarray]:
    """Split tiles (by list length) into at most ``_MAX_BUCKETS`` groups, minimizing padding."""
    order = np.argsort(lengths, kind="stable")
    ls = lengths[order]
    n = len(ls)
    cands = np.unique(
        np.concatenate(
            [np.searchsorted(ls, np.quantile(ls, np.linspace(0, 1, 65)[1:-1]), "right"), [n]]
        )
    )
    cands = cands[(cands > 0) & (cands <= n)]
    best = (ls[-1] * n, [n])
    for i in cands:
        for j in cands:
            if j <= i or j >= n:
                continue
            cost = ls[i - 1] * i + ls[j - 1] * (j - i) + ls[-1] * (n - j)
            if cost < best[0]:
                best = (cost, [i, j, n])
        if i < n:
            cost = ls[i - 1] * i + ls[-1] * (n - i)
            if cost < best[0]:
                best = (cost, [i, n])
    groups, start = [], 0
    for stop in best[1]:
        groups.append(order[start:stop])
        start = stop
    return groups


def make_plan(
    src_dirs: np.ndarray,
    src_omega: np.ndarray,
    src_tiles: np.ndarray,
    dst_dirs: np.ndarray,
    dst_tiles: np.ndarray,
    exponent: float,
    tol: float = TOL,
) -> Plan:
    """The static plan for ``lobe_sums`` (all inputs NumPy; directions unit, float64).

    ``src_tiles``/``dst_tiles`` group flat indices into spatially compact tiles (``-1``
    padding), e.g. from :func:`tile_grid`.  Sources with zero solid angle are dropped.
    """
    s = float(exponent)
    src_dirs = np.asarray(src_dirs, np.float64)
    dst_dirs = np.asarray(dst_dirs, np.float64)
    omega = np.asarray(src_omega, np.float64)
    ns, nt = len(src_dirs), len(dst_dirs)
    keep = omega > 0
    src_tiles = np.where((src_tiles >= 0) & keep[np.maximum(src_tiles, 0)], src_tiles, -1)
    src_tiles = src_tiles[(src_tiles >= 0).any(axis=1)]

    # Each target's largest weight (its nearest source) and a lower bound on its
    # normalization (the nearest sources' weights), both relative to that largest weight.
    live = np.flatnonzero(keep)
    k = min(_NEAREST, len(live))
    _, near = cKDTree(src_dirs[live]).query(dst_dirs, k=k, workers=-1)
    near = live[np.asarray(near).reshape(nt, k)]
    x = np.sum((src_dirs[near] - dst_dirs[:, None, :]) ** 2, axis=-1) / 2
    logw = np.where(x < 1, s * np.log1p(-np.where(x < 1, x, 0)), -np.inf)
    shift = logw.max(axis=1)
    # A target with no source within 90 degrees (only possible for a half-sphere domain) has
    # no weight at all; give it a harmless shift and the widest cap.
    none = ~np.isfinite(shift)
    shift = np.where(none, 0.0, shift)
    rel = np.log(np.sum(omega[near] * np.exp(logw - shift[:, None]), axis=1) + none)
    lam = np.log(omega[keep].sum() / tol) - rel
    cap_cos = np.exp((shift - lam) / s)  # weights below exp(shift - lam) are skipped
    cap = np.arccos(np.clip(cap_cos, -1, 1))

    # Tile caps and the source tiles within reach of each target tile.
    valid_t = dst_tiles >= 0
    t_centre, _ = _tile_caps(dst_dirs, dst_tiles)
    reach = np.where(
        valid_t,
        _angles(dst_dirs[np.maximum(dst_tiles, 0)], t_centre[:, None, :])
        + cap[np.maximum(dst_tiles, 0)],
        0,
    ).max(axis=1)
    s_centre, s_radius = _tile_caps(src_dirs, src_tiles)
    tree = cKDTree(s_centre)
    limit = np.minimum(reach + s_radius.max(), np.pi)
    cands = tree.query_ball_point(t_centre, 2 * np.sin(limit / 2) + 1e-9)
    lists = []
    for a, cand in enumerate(cands):
        cand = np.asarray(sorted(cand), np.int64)
        ang = _angles(s_centre[cand], t_centre[a])
        lists.append(cand[ang <= reach[a] + s_radius[cand]])
    lengths = np.array([len(x) for x in lists])
    exact = int(np.sum(1 - cap_cos) / 2 * ns) if ns else 0

    mode = _mode(s, float(1 - cap_cos.min()), float(-shift.min()))
    # The power mode multiplies by exp(-shift) instead of subtracting shift in the exponent.
    sh, sh_pad = (np.exp(-shift), 1.0) if mode[0] == "power" else (shift, 0.0)
    pad_tile = len(src_tiles)
    src_tiles = np.concatenate([src_tiles, np.full((1, src_tiles.shape[1]), -1)])
    buckets, pairs = [], 0
    for group in _buckets_of(lengths):
        if len(group) == 0:
            continue
        kmax = max(1, int(lengths[group].max()))
        lst = np.full((len(group), kmax), pad_tile, np.int32)
        for row, a in enumerate(group):
            lst[row, : lengths[a]] = lists[a]
        tgt = dst_tiles[group]
        safe = np.maximum(tgt, 0)
        buckets.append(
            Bucket(
                targets=np.where(tgt >= 0, tgt, nt).astype(np.int32),
                q=dst_dirs[safe].astype(np.float32),
                shift=np.where(tgt >= 0, sh[safe], sh_pad).astype(np.float32),
                lists=lst,
            )
        )
        pairs += len(group) * tgt.shape[1] * kmax * src_tiles.shape[1]
    return Plan(
        n_sources=ns,
        n_targets=nt,
        exponent=s,
        src_tiles=np.where(src_tiles >= 0, src_tiles, ns).astype(np.int32),
        tile_dirs=np.where(
            (src_tiles >= 0)[..., None], src_dirs[np.maximum(src_tiles, 0)], 0
        ).astype(np.float32),
        buckets=tuple(buckets),
        mode=mode,
        pairs=pairs,
        exact_pairs=exact,
    )


def _horner(coef, x):
    acc = jnp.full_like(x, coef[-1])
    for c in coef[-2::-1]:
        acc = acc * x + c
    return acc


def _power(x, n: int, complement: int):
    """``(1 - x)^n`` for an integer ``n >= 1`` by binary exponentiation (unrolled).

    The first ``complement`` squarings run on ``y = 1 - c^(2^k)`` (``y <- y (2 - y)``, and
    products ``1 - (a + b - a b)``), which keeps the digits of ``c`` near 1 that float32
    cannot hold; the rest on ``c^(2^k)`` itself.
    """
    acc_y = acc = base = None
    y, k = x, 0
    while n:
        bit, n = n & 1, n >> 1
        if k < complement:
            if bit:
                acc_y = y if acc_y is None else acc_y + y - acc_y * y
            if n:
                y = y * (2 - y)
        else:
            if base is None:
                base = 1 - y
                acc = None if acc_y is None else 1 - acc_y
            if bit:
                acc = base if acc is None else acc * base
            if n:
                base = base * base
        k += 1
    return 1 - acc_y if acc is None else acc


def _chord(q, d):
    """``1 - q . d`` as ``|q - d|^2 / 2``: accurate for nearly parallel unit vectors."""
    return 0.5 * sum((q[:, j : j + 1] - d[None, :, j]) ** 2 for j in range(3))


def _block(q, shift, d, v, s, mode):
    """``[M, K]`` weights of targets ``q[M, 3]`` on sources ``d[K, 3]``, times ``v[K, C]``.

    ``mode`` (static, from the plan): ``("power", n, coef, complement)``:
    ``w = c^n p(1 - c)`` by squaring (:func:`_power`; ``1 - c`` from the chord when
    ``complement``) with ``p`` a polynomial for ``c^(s - n)`` (``None``: 1), and ``shift``
    holding each target's factor ``exp(-shift)``; ``("exp", coef, chord, 0)``:
    ``w = exp(-s x g(x) - shift)``, ``x = 1 - c`` (from the chord when ``chord``), ``g`` a
    polynomial for ``-log(1 - x) / x`` (``None``: ``log1p``).
    """
    kind, param, extra, complement = mode
    if kind == "power":
        if complement:
            x = _chord(q, d)
            pos = x < 1
        else:
            c = q @ d.T
            x, pos = 1 - c, c > 0
        w = _power(x, param, complement)
        if extra is not None:
            w = w * _horner(extra, x)
        return (jnp.where(pos, w, 0.0) * shift[:, None]) @ v
    x = _chord(q, d) if extra else 1 - q @ d.T
    pos = x < 1
    xs = jnp.where(pos, x, 0.0)
    logc = jnp.log1p(-xs) if param is None else -xs * _horner(param, xs)
    # (capped so that a padding source's weight stays finite: 0 x inf would be NaN)
    w = jnp.where(pos, jnp.exp(jnp.minimum(s * logc - shift[:, None], 80.0)), 0.0)
    return w @ v


@functools.partial(jax.jit, static_argnames=("mode", "n_targets"))
def _sums(arrays, vals, s, *, mode, n_targets):
    tile_dirs, src_tiles, buckets = arrays
    c = vals.shape[-1]
    # Padding sources have direction 0 (c = 0, x = 1/2: a finite weight) and value 0.
    tile_vals = jnp.concatenate([vals, jnp.zeros((1, c), vals.dtype)])[src_tiles]
    out = jnp.zeros((n_targets + 1, c), jnp.float32)
    for q, shift, lists, targets in buckets:

        def one(args):
            qa, sa, ids = args
            d = tile_dirs[ids].reshape(-1, 3)
            v = tile_vals[ids].reshape(-1, c)
            return _block(qa, sa, d, v, s, mode)

        part = jax.lax.map(one, (q, shift, lists))
        out = out.at[targets.reshape(-1)].set(part.reshape(-1, c))
    return out[:-1]


def lobe_sums(plan: Plan, src_values, exponent) -> jax.Array:
    """``[n_targets, C + 1]``: per target ``sum_i w_i v_i`` over the plan's sources, for
    ``src_values = [Omega L, Omega]`` (``[n_sources, C + 1]``, the plan's source order); ``w``
    is relative to each target's largest weight.  The last column is the normalization."""
    vals = jnp.asarray(src_values, jnp.float32)
    s = jnp.asarray(exponent, jnp.float32)
    return _sums(plan.device_arrays, vals, s, mode=plan.mode, n_targets=plan.n_targets)
