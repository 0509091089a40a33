"""Step 1 of the rasterizer: clipping in clip space (the near plane, the user's clip distance,
the guard planes), and the screen-space set-up of edges (step 2)."""

from __future__ import annotations

import math

import jax.numpy as jnp

_SQRT3_2 = math.sqrt(3.0) / 2
_GUARD_DIRECTIONS = ((0.0, 1.0), (-_SQRT3_2, -0.5), (_SQRT3_2, -0.5))


def _guard_beta(shape) -> float:
    """The guard planes' ``beta``: 64, less for large images so that clipped vertices stay
    within about 2^14 pixels of the image (where 1/256-pixel snapping is exact in float32),
    and at least 3 (the planes must contain GL's view volume, which needs beta >= 2.37)."""
    return float(min(64.0, max(3.0, 2.0**14 / max(shape) - 1.5)))


def _planes(shape, user: bool) -> tuple[tuple[float, ...], ...]:
    """Clip planes as coefficients of ``(x, y, z, w[, u])`` (``u``: the user clip distance);
    a point is kept where every plane's value is >= 0."""
    beta = _guard_beta(shape)
    tail = (0.0,) if user else ()
    planes = [(0.0, 0.0, 1.0, 1.0, *tail)]  # near: z + w >= 0
    if user:
        planes.append((0.0, 0.0, 0.0, 0.0, 1.0))
    planes += [(-c, -s, -1.0, beta, *tail) for c, s in _GUARD_DIRECTIONS]
    return tuple(planes)


def _plane_values(v, planes):
    """Each plane's value at points ``v [..., D]`` -> ``[..., P]``: the non-zero terms summed
    in a fixed order, so a vertex gets bitwise the same values wherever it is evaluated."""
    out = []
    for coef in planes:
        acc = None
        for k, a in enumerate(coef):
            if a == 0:
                continue
            term = v[..., k] if a == 1 else a * v[..., k]
            acc = term if acc is None else acc + term
        out.append(acc)
    return jnp.stack(out, -1)


def _cut(pa, pb, da, db):
    """Where segment ``(a, b)`` crosses ``d = 0``; the endpoints are put in a canonical
    (lexicographic) order first, so both triangles of an edge make bitwise the same point."""
    swap = _lex_less(pb, pa)
    p0, p1 = jnp.where(swap[..., None], pb, pa), jnp.where(swap[..., None], pa, pb)
    d0, d1 = jnp.where(swap, db, da), jnp.where(swap, da, db)
    denom = d0 - d1
    t = d0 / jnp.where(denom != 0, denom, 1.0)
    return p0 + t[..., None] * (p1 - p0)


def _clip_one(tri, d):
    """Clip triangles ``[F, 3, D]`` to ``d >= 0`` (``d [F, 3]``: one plane's values).

    Returns two slots per triangle: vertices ``[F, 2, 3, D]`` and validity ``[F, 2]``; the
    corner order (orientation) is kept.
    """
    inside = d >= 0
    n_in = jnp.sum(inside, axis=-1)
    # Rotate each triangle so that its odd vertex (the only one inside, or the only one
    # outside) comes first; a rotation keeps the orientation.
    lone_in = n_in == 1
    lone = jnp.where(lone_in, jnp.argmax(inside, -1), jnp.argmin(inside, -1))
    order = (lone[:, None] + jnp.arange(3)[None, :]) % 3
    rt = jnp.take_along_axis(tri, order[:, :, None], axis=1)
    rd = jnp.take_along_axis(d, order, axis=1)
    q01 = _cut(rt[:, 0], rt[:, 1], rd[:, 0], rd[:, 1])
    q02 = _cut(rt[:, 0], rt[:, 2], rd[:, 0], rd[:, 2])
    v0, v1, v2 = rt[:, 0], rt[:, 1], rt[:, 2]
    # One vertex inside: (v0, q01, q02).  Two inside (v0 outside): the quad (q01, v1, v2, q02)
    # as (q01, v1, v2) and (q01, v2, q02).
    lone3 = lone_in[:, None, None]
    full = (n_in == 3)[:, None, None]
    first_v = jnp.where(
        full, tri, jnp.where(lone3, jnp.stack([v0, q01, q02], 1), jnp.stack([q01, v1, v2], 1))
    )
    verts = jnp.stack([first_v, jnp.stack([q01, v2, q02], 1)], 1)
    valid = jnp.stack([n_in > 0, n_in == 2], 1)
    return verts, valid


def _clip_polygon(tri, planes):
    """Clip triangles ``[C, 3, D]`` to every plane in turn (Sutherland-Hodgman) and fan the
    convex polygons that remain: vertices ``[C, N - 2, 3, D]`` and validity ``[C, N - 2]``
    with ``N = 3 + len(planes)`` (each plane adds at most one corner to a convex polygon)."""
    c, _, dim = tri.shape
    n_max = 3 + len(planes)
    verts = jnp.zeros((c, n_max, dim), tri.dtype).at[:, :3].set(tri)
    count = jnp.full((c,), 3, jnp.int32)
    idx = jnp.arange(n_max, dtype=jnp.int32)[None, :]
    rows = jnp.arange(c, dtype=jnp.int32)[:, None]
    for plane in planes:
        d = _plane_values(verts, (plane,))[..., 0]  # [C, N]
        valid = idx < count[:, None]
        nxt = jnp.where(idx + 1 < count[:, None], idx + 1, 0)
        vn = jnp.take_along_axis(verts, nxt[..., None], axis=1)
        dn = jnp.take_along_axis(d, nxt, axis=1)
        inside, inside_n = d >= 0, dn >= 0
        q = _cut(verts, vn, d, dn)
        # Per edge (corner i to corner i + 1): corner i if inside, then the crossing if any.
        keep = jnp.stack([valid & inside, valid & (inside != inside_n)], 2).reshape(c, 2 * n_max)
        cand_v = jnp.stack([verts, q], 2).reshape(c, 2 * n_max, dim)
        at = jnp.where(keep, jnp.cumsum(keep, axis=1) - 1, n_max)  # n_max: dropped
        verts = jnp.zeros_like(verts).at[rows, at].set(cand_v, mode="drop")
        count = jnp.minimum(jnp.sum(keep, axis=1), n_max).astype(jnp.int32)
    k = jnp.arange(1, n_max - 1)
    fan_v = jnp.stack(
        [jnp.broadcast_to(verts[:, :1], (c, n_max - 2, dim)), verts[:, 1:-1], verts[:, 2:]], 2
    )
    return fan_v, k[None, :] + 1 < count[:, None]


def _lex_less(a, b):
    """``a < b`` lexicographically over the last axis (for canonical edge order)."""
    less = jnp.zeros(a.shape[:-1], bool)
    equal = jnp.ones(a.shape[:-1], bool)
    for k in range(a.shape[-1]):
        less = less | (equal & (a[..., k] < b[..., k]))
        equal = equal & (a[..., k] == b[..., k])
    return less


def _screen(v, h, w):
    """Clip ``[..., 4+]`` -> screen ``x, y`` (pixels, row 0 at the top), ``z_ndc``, ``w``
    (finite only where ``w != 0``; the set-up drops slots with a corner at ``w <= 0``)."""
    wc = v[..., 3]
    inv = 1.0 / jnp.where(wc != 0, wc, 1.0)
    x = (v[..., 0] * inv + 1) * (0.5 * w)
    y = (1 - v[..., 1] * inv) * (0.5 * h)
    return x, y, v[..., 2] * inv, wc


def _edges(x, y):
    """Canonical edges of triangles ``x, y [..., 3]`` (screen, snapped): for edge ``k`` (from
    corner ``k + 1`` to ``k + 2``) the coefficients ``(a, b)`` and base point ``(x0, y0)`` of
    ``e(p) = a (px - x0) + b (py - y0)`` with the endpoints in a canonical order (by position),
    and the sign that orients the edge as the triangle traverses it.  On the 1/256-pixel grid
    the differences are exact in float32, and the triangles sharing an edge evaluate bitwise
    the same expression."""
    out = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        xi, yi, xj, yj = x[..., i], y[..., i], x[..., j], y[..., j]
        swap = (xj < xi) | ((xj == xi) & (yj < yi))
        x0, y0 = jnp.where(swap, xj, xi), jnp.where(swap, yj, yi)
        x1, y1 = jnp.where(swap, xi, xj), jnp.where(swap, yi, yj)
        out.append((y0 - y1, x1 - x0, x0, y0, jnp.where(swap, -1.0, 1.0)))
    return out
