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
  the weights ``w`` and ``w @ [Omega L, Omega]`` as dense blocks of at most ``_CHUNK`` sources
  (a long list is cut into several rows whose partial sums are added up).

**Accuracy.**  The guarantee (``TOL``): every value is within ``TOL`` times the map's mean
absolute value plus ``TOL`` of itself of the definition evaluated exactly, for every exponent
``0 < s <= MAX_EXPONENT`` and any non-negative map.  The truncation is given half of it
(``TRUNCATION_TOL``, proved above); the other half is left to float32 rounding, which the
engine keeps near ``1e-6`` of a value (measured at most ``1.6e-6`` on random HDR cubes for
``s`` from 1 to ``1e4``, ``tests/test_prefilter_accuracy.py``):

* *weights*: a weight ``c^s`` is a function of ``x = 1 - c``, and an absolute error ``dx``
  becomes a relative weight error ``s dx / c``.  ``1 - q . d`` in float32 has ``dx`` near
  ``6e-8`` (the spacing of floats below 1), which is ``1.2e-4`` of a weight at ``s = 2048``;
  so ``x`` always comes from the chord ``|q - d|^2 / (2 |q| |d|)`` (:func:`_chord`), whose error
  is relative, a few ``6e-8`` of ``x``, i.e. of the weight ``s x = -log(w)`` times that (``s x``
  is at most ``lambda_t``, about 30, in a cap).  The map's own float32 directions are used as
  they are (they are what the definition normalizes; rounding the normalized vectors to float32
  would move them by ``6e-8`` again).  ``c^n`` is then computed by squaring with the first
  squarings on the complement ``1 - c^(2^k)`` (accurate in float32 near ``c = 1``), so that the
  rounding of ``c^(2^k)`` where the complement is no longer small is amplified by at most 16
  squarings (:func:`_mode`, :func:`_power`).  Measured relative weight errors: below ``7e-7``
  within ``e^-1`` of a lobe's peak and ``3e-6`` down to ``e^-5`` for ``s`` from 7 to ``1e4``;
  for wide lobes near the horizon (``c -> 0``) the error is absolute instead, about ``2e-7``
  of the peak weight (``c`` is known to float32's spacing near 1).
* *sums*: a float32 dot product accumulates a running sum; once one large term (a sun) is in
  it, each smaller term is rounded to its spacing, so the error grows with the length of the
  sum (``4.5e-6`` of a value over 2048 texels, measured).  The sums are therefore cut into
  pieces of at most ``_CHUNK`` sources whose partial sums are added afterwards.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import zipfile

import jax
import jax.numpy as jnp
import numpy as np

from .. import _cache

__all__ = ["Plan", "dump_plan", "lobe_sums", "make_plan", "parse_plan", "tile_grid"]

#: The accuracy guarantee: a value is within ``TOL`` of the map's mean absolute value plus
#: ``TOL`` of the value (module docstring).
TOL = 0.5e-5
#: The truncation's share of it (proved); the rest is left to float32 rounding (measured).
TRUNCATION_TOL = 0.25e-5
#: The largest exponent the engine (and its guarantee) covers.
MAX_EXPONENT = 1e4
_NEAREST = 8  # source texels whose weights bound each target's normalization from below
_MAX_BUCKETS = 3
_CHUNK = 512  # sources per partial sum (see "Accuracy" above)
_MAP_BATCH = 8  # rows per step of the lax.map (amortizes its per-step overhead)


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
    targets: np.ndarray  # [nA + 1, M] int32 flat target indices (n_targets = padding)
    q: np.ndarray  # [nA + 1, M, 4] float32 target directions and 1 / (2 |q|) (see _chord)
    shift: np.ndarray  # [nA + 1, M] float32: s log c of each target's nearest source (or exp(-it))
    rows: np.ndarray  # [R] int32: the target tile of each row (nA: an empty padding row)
    lists: np.ndarray  # [R, K] int32 source-tile ids (the last tile is empty padding)


@dataclasses.dataclass(frozen=True, eq=False)
class Plan:
    """Static geometry of one prefiltering job (see the module docstring)."""

    n_sources: int
    n_targets: int
    exponent: float
    src_tiles: np.ndarray  # [nB + 1, b*b] int32 flat source indices (n_sources = padding)
    tile_dirs: np.ndarray  # [4, nB + 1, b*b] float32 directions and 1 / |d| (padding: 0, 1)
    buckets: tuple[Bucket, ...]
    mode: tuple  # how _weights computes weights (static)
    pairs: int  # target-source pairs evaluated, padding included
    exact_pairs: int  # about how many pairs per-target caps alone would need

    @functools.cached_property
    def device_arrays(self):
        """The plan's arrays on the device (made once): source-tile directions, source-tile
        indices and per bucket ``(q, shift, lists, targets)``.  Made eagerly even when first
        asked for inside a caller's trace (the plan outlives it): one ``device_put`` of the
        NumPy arrays, a transfer that compiles nothing."""
        arrays = (
            tuple(np.ascontiguousarray(c) for c in self.tile_dirs),
            self.src_tiles,
            tuple((b.q, b.shift, b.rows, b.lists, b.targets) for b in self.buckets),
        )
        with jax.ensure_compile_time_eval():
            return jax.device_put(arrays)

    @property
    def pairs_brute(self) -> int:
        return self.n_sources * self.n_targets


#: Bumped whenever what a plan holds, or how it is made, changes (saved plans of another
#: version are not read).
PLAN_FORMAT = 2


def _plan_checksum(arrays: dict, meta: dict) -> str:
    """SHA-256 of a plan file's arrays (names, dtypes, shapes, bytes) and header."""
    parts = [json.dumps(meta, sort_keys=True).encode()]
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        parts += [name.encode(), a.dtype.str.encode(), repr(a.shape).encode(), a.tobytes()]
    return _cache.checksum(*parts)


def dump_plan(plan: Plan, key: str) -> bytes:
    """``plan`` as the bytes of an ``.npz`` file: its arrays and a JSON header holding
    ``key`` (the job it plans) and a checksum of the whole, which :func:`parse_plan` checks."""
    arrays = {"src_tiles": plan.src_tiles, "tile_dirs": plan.tile_dirs}
    for i, b in enumerate(plan.buckets):
        for f in dataclasses.fields(Bucket):
            arrays[f"b{i}_{f.name}"] = getattr(b, f.name)
    meta = {
        "format": PLAN_FORMAT,
        "key": key,
        "n_sources": plan.n_sources,
        "n_targets": plan.n_targets,
        "exponent": plan.exponent,
        "buckets": len(plan.buckets),
        "mode": [plan.mode[0], plan.mode[1], plan.mode[2], plan.mode[3]],
        "pairs": plan.pairs,
        "exact_pairs": plan.exact_pairs,
    }
    meta["sha256"] = _plan_checksum(arrays, meta)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def parse_plan(data: bytes, key: str) -> Plan | None:
    """The plan :func:`dump_plan` wrote for ``key``, or ``None`` for anything else: another
    format version, another job's plan (a renamed or swapped file), a damaged file (its
    checksum).  Read with ``allow_pickle=False``: nothing in the file can run."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            if not isinstance(meta, dict) or meta.get("format") != PLAN_FORMAT:
                return None
            if meta.get("key") != key:
                return None
            arrays = {name: z[name] for name in z.files if name != "meta"}
            stored = meta.pop("sha256", None)
            if stored != _plan_checksum(arrays, meta):
                return None
            kind, param, extra, complement = meta["mode"]
            tup = lambda x: None if x is None else tuple(x)  # noqa: E731  (JSON lists)
            param = tup(param) if isinstance(param, list) else param
            buckets = tuple(
                Bucket(**{f.name: arrays[f"b{i}_{f.name}"] for f in dataclasses.fields(Bucket)})
                for i in range(meta["buckets"])
            )
            return Plan(
                n_sources=meta["n_sources"],
                n_targets=meta["n_targets"],
                exponent=meta["exponent"],
                src_tiles=arrays["src_tiles"],
                tile_dirs=arrays["tile_dirs"],
                buckets=buckets,
                mode=(kind, param, tup(extra), complement),
                pairs=meta["pairs"],
                exact_pairs=meta["exact_pairs"],
            )
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
        return None


def _unit64(d) -> np.ndarray:
    d = np.asarray(d, np.float64)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _with_norms(d, scale: float) -> np.ndarray:
    """``[..., 4]`` float32: the directions as float32 and ``scale / |d|`` (from float64)."""
    d32 = np.asarray(d, np.float32)
    n = np.linalg.norm(d32.astype(np.float64), axis=-1, keepdims=True)
    return np.concatenate([d32, (scale / n).astype(np.float32)], axis=-1)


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
    """How :func:`_weights` computes a plan's weights; ``x_max`` = largest ``1 - c`` in a cap.

    ``x = 1 - c`` always comes from the chord (module docstring, "Accuracy").  Power mode:
    ``c^n`` by squaring, the first ``n.bit_length() - 4`` squarings on the complement
    ``1 - c^(2^k)`` (see :func:`_power`), so that rounding ``c^(2^k)`` to float32 (relative
    error ``3e-8``) is amplified by at most 16 (``n < 2^(k + 4)``) rather than by ``n``; times a
    polynomial in ``x`` for ``c^f``, ``f = s - n``.  ``c^s`` must stay far from float32
    underflow at each target's nearest source (``shift = s log c_near``; the weights are
    multiplied by ``exp(-shift)``), else exp mode: ``exp(s log c - shift)``,
    ``log c = -x g(x)`` with ``g`` a polynomial fitted to ``-log(1 - x) / x`` (``log1p`` for
    wide caps), whose relative weight error is ``s x`` times that of ``x`` and ``g``.
    """
    n, f = math.floor(s), s - math.floor(s)
    if n >= 1 and max_shift < 40:
        coef = None
        if f > 0:
            coef = _fit(lambda x: (1 - x) ** f, x_max, 1e-7, weight=lambda x: (1 - x) ** n)
        if f == 0 or coef is not None:
            return ("power", n, coef, max(0, n.bit_length() - 4))
    coef = _fit(_neg_log1m_over_x, x_max, 1e-7 / s) if x_max <= 0.5 else None
    return ("exp", coef, None, 0)


def _row_tiles(kmax: int, tile: int) -> int:
    """Source tiles per row for lists of up to ``kmax`` tiles of ``tile`` sources: rows of at
    most about ``_CHUNK`` sources, as even as possible."""
    rows = max(1, -(-kmax * tile // _CHUNK))
    return -(-kmax // rows)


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
    tol: float = TRUNCATION_TOL,
) -> Plan:
    """The static plan for ``lobe_sums`` (all inputs NumPy).

    ``src_tiles``/``dst_tiles`` group flat indices into spatially compact tiles (``-1``
    padding), e.g. from :func:`tile_grid`.  Sources with zero solid angle are dropped.
    Directions need not be exactly unit (within ``1e-6``): the plan's geometry uses them
    normalized in float64; the sums use float32 directions verbatim when given float32 (a
    map's own texel directions, which the definition normalizes; the chord of two nearly unit
    vectors divided by their lengths is accurate *relative* to ``1 - cos``), or rounded to
    float32 when given float64 (rounding a unit vector moves it by ``~6e-8``: a relative weight
    error near ``s 6e-8 |q - d|``).
    """
    s = float(exponent)
    src4 = _with_norms(src_dirs, 1.0)
    dst4 = _with_norms(dst_dirs, 0.5)
    src_dirs = _unit64(src_dirs)
    dst_dirs = _unit64(dst_dirs)
    omega = np.asarray(src_omega, np.float64)
    ns, nt = len(src_dirs), len(dst_dirs)
    keep = omega > 0
    src_tiles = np.where((src_tiles >= 0) & keep[np.maximum(src_tiles, 0)], src_tiles, -1)
    src_tiles = src_tiles[(src_tiles >= 0).any(axis=1)]

    from scipy.spatial import cKDTree  # here: only planning needs it (0.25 s to import)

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
        # A target tile's list is cut into rows of `per` tiles, each summed on its own (see
        # "Accuracy"); the rows' partial sums are added into the target's total.  Rows of
        # nothing pad the bucket to whole steps of the lax.map.
        lens = lengths[group]
        per = _row_tiles(max(1, int(lens.max())), src_tiles.shape[1])
        counts = np.maximum(1, -(-lens // per))
        n_rows = -(-int(counts.sum()) // _MAP_BATCH) * _MAP_BATCH
        first = np.cumsum(counts) - counts  # each tile's first row
        lst = np.full((n_rows, per), pad_tile, np.int32)
        tile_of = np.repeat(np.arange(len(group)), lens)
        pos = np.arange(int(lens.sum())) - (np.cumsum(lens) - lens)[tile_of]
        if len(tile_of):
            lst[first[tile_of] + pos // per, pos % per] = np.concatenate([lists[a] for a in group])
        tile_rows = np.full(n_rows, len(group), np.int32)
        tile_rows[: counts.sum()] = np.repeat(np.arange(len(group)), counts)
        tgt = np.concatenate([dst_tiles[group], np.full((1, dst_tiles.shape[1]), -1)])
        safe = np.maximum(tgt, 0)
        valid = tgt >= 0
        buckets.append(
            Bucket(
                targets=np.where(valid, tgt, nt).astype(np.int32),
                q=np.where(valid[..., None], dst4[safe], np.float32([0, 0, 1, 0.5])),
                shift=np.where(valid, sh[safe], sh_pad).astype(np.float32),
                rows=tile_rows,
                lists=lst,
            )
        )
        pairs += lst.size * dst_tiles.shape[1] * src_tiles.shape[1]
    return Plan(
        n_sources=ns,
        n_targets=nt,
        exponent=s,
        src_tiles=np.where(src_tiles >= 0, src_tiles, ns).astype(np.int32),
        tile_dirs=np.moveaxis(
            np.where(
                (src_tiles >= 0)[..., None],
                src4[np.maximum(src_tiles, 0)],
                np.float32([0, 0, 0, 1]),
            ),
            -1,
            0,
        ),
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
    """``x = 1 - cos`` between ``q[M, 4]`` and ``d = (x, y, z, 1 / |d|)``, four ``[K]`` arrays
    (directions and the factors of :func:`_with_norms`), from the chord: ``[M, K]``.

    ``|q - d|^2 = 2 |q| |d| (1 - cos) + (|q| - |d|)^2``, so ``x = |q - d|^2 / (2 |q| |d|)`` to
    within ``(|q| - |d|)^2 ~ 1e-14``: accurate to a few float32 roundings *relative* to ``x``,
    near ``c = 1`` (where a dot product's error, near ``6e-8`` absolute, is amplified by the
    exponent) and near ``c = 0`` (where float32 vectors' lengths, ``1 +- 1e-7``, would bias
    ``c`` by ``1e-7`` without the factors) alike.
    """
    # (Separate [K] buffers: XLA's CPU loops are several times slower with broadcasts of
    # slices of one [K, 4] array.)
    chord = sum((q[..., j : j + 1] - d[j][..., None, :]) ** 2 for j in range(3))
    return chord * q[..., 3:4] * d[3][..., None, :]


def _weights(q, shift, d, s, mode):
    """``[M, K]`` weights of targets ``q[M, 4]`` on sources ``d`` (see :func:`_chord`),
    relative to each target's ``shift`` (see :class:`Bucket`); 0 where ``c <= 0``.

    ``mode`` (static, from the plan): ``("power", n, coef, complement)``:
    ``w = c^n p(x)`` by squaring (:func:`_power`) with ``p`` a polynomial for ``c^(s - n)``
    (``None``: 1), and ``shift`` holding each target's factor ``exp(-shift)``;
    ``("exp", coef, None, 0)``: ``w = exp(-s x g(x) - shift)``, ``g`` a polynomial for
    ``-log(1 - x) / x`` (``None``: ``log1p``).  ``x = 1 - c`` from the chord in both.
    """
    kind, param, extra, complement = mode
    x = _chord(q, d)
    pos = x < 1
    if kind == "power":
        w = _power(x, param, complement)
        if extra is not None:
            w = w * _horner(extra, x)
        return jnp.where(pos, w, 0.0) * shift[..., None]
    xs = jnp.where(pos, x, 0.0)
    logc = jnp.log1p(-xs) if param is None else -xs * _horner(param, xs)
    # (capped so that a padding source's weight stays finite: 0 x inf would be NaN)
    return jnp.where(pos, jnp.exp(jnp.minimum(s * logc - shift[..., None], 80.0)), 0.0)


@functools.partial(jax.jit, static_argnames=("mode", "n_targets"))
def lobe_sums(arrays, vals, s, *, mode, n_targets) -> jax.Array:
    """``[n_targets, C + 1]``: per target ``sum_i w_i v_i`` over a plan's sources, for
    ``vals = [Omega L, Omega]`` (float32 ``[n_sources, C + 1]``, the plan's source order) and
    the exponent ``s``; ``w`` is relative to each target's largest weight, and the last column
    is the normalization.  ``arrays`` is the plan's :attr:`Plan.device_arrays` (arguments, not
    constants folded into the program), ``mode`` and ``n_targets`` its static fields: callable
    inside a caller's ``jit``."""
    tile_dirs, src_tiles, buckets = arrays
    c = vals.shape[-1]
    # Padding sources have direction 0 (x = 1/2 for a unit q: a finite weight) and value 0.
    tile_vals = jnp.concatenate([vals, jnp.zeros((1, c), vals.dtype)])[src_tiles]
    out = jnp.zeros((n_targets + 1, c), jnp.float32)
    for q, shift, rows, lists, targets in buckets:

        def step(args, q=q, shift=shift):
            # _MAP_BATCH rows at once, written batched (what lax.map's batch_size would make of
            # one row through vmap, without tracing the row through vmap's batching rules).
            row, ids = args  # [B], [B, K]
            b = ids.shape[0]
            d = tuple(t[ids].reshape(b, -1) for t in tile_dirs)
            v = tile_vals[ids].reshape(b, -1, c)
            return jnp.matmul(_weights(q[row], shift[row], d, s, mode), v)

        # Rows of one target tile hold consecutive pieces of its source list: add them up.
        # (The plan pads every bucket to whole steps of _MAP_BATCH rows.)
        n_steps = rows.shape[0] // _MAP_BATCH
        part = jax.lax.map(
            step,
            (rows.reshape(n_steps, _MAP_BATCH), lists.reshape(n_steps, _MAP_BATCH, -1)),
        )
        out = out.at[targets[rows].reshape(-1)].add(part.reshape(-1, c))
    return out[:-1]
