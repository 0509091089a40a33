r"""Visibility: which triangle covers each pixel, and where (the discrete half of rendering).

Pipeline (all static shapes, one ``jit``):

1. **Clip** each triangle against the near plane ``z = -w`` in clip space (a triangle becomes at
   most two; each keeps the barycentric coordinates of its corners in the original triangle).
2. **Set up** in screen space: pixel ``(i, j)`` has its centre at ``x = j + 1/2``,
   ``y = i + 1/2`` with ``x = (x_ndc + 1) W / 2`` and ``y = (1 - y_ndc) H / 2``: **row 0 is the
   top of the image (NDC y = +1)**, as in an image file.  Edge functions are evaluated from
   coefficients computed once per *edge*, with its endpoints in a canonical order (by screen
   position), so the two triangles sharing an edge see exactly opposite values: no pixel is
   missed and none is drawn twice (a pixel exactly on an edge goes to the triangle whose inward
   edge normal is lexicographically positive, a top-left style rule; one exactly on a vertex
   goes to the one triangle of the fan that a fixed infinitesimal nudge of it would enter).
   Vertex positions snap to 1/256 pixel first (GL's 8 subpixel bits), which makes "exactly on
   a vertex" a well-defined, exact test.
3. **Bin** triangles into 4 x 4 pixel tiles (``TILE``) by their bounding boxes: the work is
   one 16-pixel test per (triangle, tile) pair, so it grows with triangles plus covered
   pixels, not with their product.
4. **Resolve** with a z-buffer (nearest depth wins; equal depths: the higher triangle id).
5. **Barycentrics** of the winning triangle at each pixel centre, perspective-correct, recomputed
   *differentiably* from the clip positions (the triangle id itself is piecewise constant).

Depth is ``(z_ndc + 1) / 2`` in [0, 1] (``glDepthRange(0, 1)``); fragments beyond the far
plane are dropped.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .._validate import check_resolution, is_traced

__all__ = ["Fragments", "rasterize"]

TILE = 4


class Fragments(eqx.Module):
    """Per-pixel visibility of a rasterized mesh (``[H, W]`` images, row 0 at the top).

    ``triangle_id``: the covering face (index into ``faces``), ``-1`` for background;
    ``barycentrics``: perspective-correct barycentric coordinates ``[H, W, 3]`` of the pixel
    centre in that face (zeros for background), differentiable in the clip positions;
    ``depth``: window depth in [0, 1] (1 for background).
    """

    triangle_id: Int[Array, "H W"]
    barycentrics: Float[Array, "H W 3"]
    depth: Float[Array, "H W"]

    @property
    def mask(self) -> jax.Array:
        """``[H, W]`` bool: covered pixels."""
        return self.triangle_id >= 0


def _check_inputs(clip_positions, faces, resolution):
    check_resolution(resolution)
    pos = jnp.asarray(clip_positions)
    if pos.ndim != 2 or pos.shape[1] != 4:
        raise ValueError(f"clip_positions must have shape [V, 4]; got {tuple(pos.shape)}")
    if not jnp.issubdtype(pos.dtype, jnp.floating):
        raise TypeError(f"clip_positions must be floating point; got {pos.dtype}")
    f = jnp.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape [F, 3] (triangles); got {tuple(f.shape)}")
    if not jnp.issubdtype(f.dtype, jnp.integer):
        raise TypeError(f"faces must hold integers; got {f.dtype}")
    if f.shape[0] == 0 or pos.shape[0] == 0:
        raise ValueError("clip_positions and faces must not be empty")
    if not is_traced(faces):
        fa = np.asarray(faces)
        if fa.min() < 0 or fa.max() >= pos.shape[0]:
            bad = fa[(fa < 0) | (fa >= pos.shape[0])][0]
            raise ValueError(f"faces must index vertices in [0, {pos.shape[0] - 1}]; got {bad}")
    if not is_traced(clip_positions) and not np.all(np.isfinite(np.asarray(clip_positions))):
        raise ValueError("clip_positions must be finite")
    return pos, f.astype(jnp.int32)


def _clip_near(tri, d):
    """Clip triangles ``[F, 3, 4]`` to ``d >= 0`` (``d [F, 3]``: ``z + w`` for the near plane).

    Returns two slots per triangle: vertices ``[F, 2, 3, 4]``, their barycentric coordinates in
    the original triangle ``[F, 2, 3, 3]`` and validity ``[F, 2]``.  A new vertex on edge
    ``(a, b)`` is computed with its endpoints in a canonical order, so triangles sharing that
    edge create bitwise the same vertex; the corner order (orientation) is kept.
    """
    inside = d >= 0
    n_in = jnp.sum(inside, axis=-1)
    eye = jnp.eye(3, dtype=tri.dtype)
    # Rotate each triangle so that its odd vertex (the only one inside, or the only one
    # outside) comes first; a rotation keeps the orientation.
    lone_in = n_in == 1
    lone = jnp.where(lone_in, jnp.argmax(inside, -1), jnp.argmin(inside, -1))
    order = (lone[:, None] + jnp.arange(3)[None, :]) % 3
    rt = jnp.take_along_axis(tri, order[:, :, None], axis=1)
    rd = jnp.take_along_axis(d, order, axis=1)
    rb = eye[order]  # the rotated corners' barycentrics

    def cut(i, j):
        """Where edge (i, j) of the rotated triangle crosses d = 0, and its barycentrics."""
        pa, pb, da, db, ba, bb = rt[:, i], rt[:, j], rd[:, i], rd[:, j], rb[:, i], rb[:, j]
        swap = _lex_less(pb, pa)
        p0, p1 = jnp.where(swap[:, None], pb, pa), jnp.where(swap[:, None], pa, pb)
        d0, d1 = jnp.where(swap, db, da), jnp.where(swap, da, db)
        b0, b1 = jnp.where(swap[:, None], bb, ba), jnp.where(swap[:, None], ba, bb)
        denom = d0 - d1
        t = d0 / jnp.where(denom != 0, denom, 1.0)
        return p0 + t[:, None] * (p1 - p0), b0 + t[:, None] * (b1 - b0)

    q01, c01 = cut(0, 1)
    q02, c02 = cut(0, 2)
    v0, v1, v2 = rt[:, 0], rt[:, 1], rt[:, 2]
    b0, b1, b2 = rb[:, 0], rb[:, 1], rb[:, 2]
    # One vertex inside: (v0, q01, q02).  Two inside (v0 outside): the quad (q01, v1, v2, q02)
    # as (q01, v1, v2) and (q01, v2, q02).
    lone3 = lone_in[:, None, None]
    full = (n_in == 3)[:, None, None]
    first_v = jnp.where(
        full, tri, jnp.where(lone3, jnp.stack([v0, q01, q02], 1), jnp.stack([q01, v1, v2], 1))
    )
    first_b = jnp.where(
        full,
        eye[None],
        jnp.where(lone3, jnp.stack([b0, c01, c02], 1), jnp.stack([c01, b1, b2], 1)),
    )
    verts = jnp.stack([first_v, jnp.stack([q01, v2, q02], 1)], 1)
    barys = jnp.stack([first_b, jnp.stack([c01, b2, c02], 1)], 1)
    valid = jnp.stack([n_in > 0, n_in == 2], 1)
    return verts, barys, valid


def _lex_less(a, b):
    """``a < b`` lexicographically over the last axis (for canonical edge order)."""
    less = jnp.zeros(a.shape[:-1], bool)
    equal = jnp.ones(a.shape[:-1], bool)
    for k in range(a.shape[-1]):
        less = less | (equal & (a[..., k] < b[..., k]))
        equal = equal & (a[..., k] == b[..., k])
    return less


def _screen(v, h, w):
    """Clip ``[..., 4]`` -> screen ``x, y`` (pixels, row 0 at the top), ``z_ndc``, ``w``."""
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


SUBPIXEL = 256.0  # vertex positions snap to 1/256 pixel, as GL rasterizers' 8 subpixel bits


def _setup(pos, faces, resolution, cull_backfaces, clip_distance=None):
    """Clipping, screen set-up, bounding boxes and tile counts of every triangle slot."""
    h, w = resolution
    f = faces.shape[0]
    tri = jax.lax.stop_gradient(pos[faces])  # [F, 3, 4]
    if clip_distance is None:
        d = tri[..., 2] + tri[..., 3]  # the near plane, z >= -w
    else:
        d = jax.lax.stop_gradient(clip_distance[faces]).astype(tri.dtype)
    sub_v, sub_b, sub_ok = _clip_near(tri, d)
    sub_v = sub_v.reshape(2 * f, 3, 4)
    sub_b = sub_b.reshape(2 * f, 3, 3)
    sub_ok = sub_ok.reshape(2 * f)
    owner = jnp.repeat(jnp.arange(f, dtype=jnp.int32), 2)

    x, y, z, _ = _screen(sub_v, h, w)
    x = jnp.round(x * SUBPIXEL) / SUBPIXEL
    y = jnp.round(y * SUBPIXEL) / SUBPIXEL
    edges = _edges(x, y)
    # Signed doubled area from the canonical edge 0 evaluated at corner 0 (consistent with the
    # per-pixel tests): < 0 means the corners run clockwise on screen (y down), i.e.
    # counter-clockwise in NDC (y up): front-facing in GL's default convention.
    a0, b0, ex0, ey0, s0 = edges[0]
    area = s0 * (a0 * (x[:, 0] - ex0) + b0 * (y[:, 0] - ey0))
    orient = jnp.where(area < 0, -1.0, 1.0)
    ok = sub_ok & (area != 0) & jnp.all(jnp.isfinite(x) & jnp.isfinite(y), -1)
    if cull_backfaces:
        ok = ok & (area < 0)

    # Pixel-centre bounding boxes, clamped to the image.
    jx0 = jnp.clip(jnp.ceil(jnp.min(x, -1) - 0.5), 0, w)
    jx1 = jnp.clip(jnp.floor(jnp.max(x, -1) - 0.5), -1, w - 1)
    iy0 = jnp.clip(jnp.ceil(jnp.min(y, -1) - 0.5), 0, h)
    iy1 = jnp.clip(jnp.floor(jnp.max(y, -1) - 0.5), -1, h - 1)
    ok = ok & (jx1 >= jx0) & (iy1 >= iy0) & (jnp.min(z, -1) <= 1)
    tx0, tx1 = (jx0 // TILE).astype(jnp.int32), (jx1 // TILE).astype(jnp.int32)
    ty0, ty1 = (iy0 // TILE).astype(jnp.int32), (iy1 // TILE).astype(jnp.int32)
    ntx = jnp.where(ok, tx1 - tx0 + 1, 0)
    nty = jnp.where(ok, ty1 - ty0 + 1, 0)
    counts = ntx * nty
    total = jnp.sum(counts)
    return dict(
        sub_v=sub_v,
        sub_b=sub_b,
        owner=owner,
        x=x,
        y=y,
        z=z,
        edges=edges,
        area=area,
        orient=orient,
        tx0=tx0,
        ty0=ty0,
        ntx=ntx,
        counts=counts,
        total=total,
    )


@functools.partial(jax.jit, static_argnames=("resolution", "cull_backfaces"))
def _pair_total(pos, faces, resolution, cull_backfaces, clip_distance=None):
    return _setup(pos, faces, resolution, cull_backfaces, clip_distance)["total"]


@functools.partial(jax.jit, static_argnames=("resolution", "cull_backfaces", "max_tile_pairs"))
def _rasterize(pos, faces, resolution, cull_backfaces, max_tile_pairs, clip_distance=None):
    h, w = resolution
    f = faces.shape[0]
    st = _setup(pos, faces, resolution, cull_backfaces, clip_distance)
    sub_v, sub_b, owner = st["sub_v"], st["sub_b"], st["owner"]
    x, y, z, edges, area, orient = st["x"], st["y"], st["z"], st["edges"], st["area"], st["orient"]
    tx0, ty0, ntx, counts, total = st["tx0"], st["ty0"], st["ntx"], st["counts"], st["total"]

    # (triangle, tile) pairs: a static-capacity expansion.
    slot = jnp.repeat(
        jnp.arange(2 * f, dtype=jnp.int32), counts, total_repeat_length=max_tile_pairs
    )
    start = jnp.cumsum(counts) - counts
    k = jnp.arange(max_tile_pairs, dtype=jnp.int32) - start[slot]
    live = jnp.arange(max_tile_pairs) < total
    nx = jnp.maximum(ntx[slot], 1)
    tile_x = tx0[slot] + k % nx
    tile_y = ty0[slot] + k // nx

    # TILE x TILE pixel tests per pair.
    oy, ox = jnp.divmod(jnp.arange(TILE * TILE, dtype=jnp.int32), TILE)
    px = tile_x[:, None] * TILE + ox[None, :]
    py = tile_y[:, None] * TILE + oy[None, :]
    cx = px.astype(jnp.float32) + 0.5
    cy = py.astype(jnp.float32) + 0.5
    inside = live[:, None] & (px < w) & (py < h)
    # A sample exactly on a corner lies exactly on both edges through it, but evaluating those
    # edges' coefficients rounds; treat it as on them, so the tie rule (a fixed infinitesimal
    # nudge of the sample) picks exactly one triangle of the fan around the vertex.
    xs, ys = x[slot], y[slot]
    at = [(cx == xs[:, k : k + 1]) & (cy == ys[:, k : k + 1]) for k in range(3)]
    lam = []
    for k, (a, b, ex, ey, s) in enumerate(edges):
        sa, sb = a[slot][:, None], b[slot][:, None]
        sgn = (s * orient)[slot][:, None]
        e = sgn * (sa * (cx - ex[slot][:, None]) + sb * (cy - ey[slot][:, None]))
        e = jnp.where(at[(k + 1) % 3] | at[(k + 2) % 3], 0.0, e)
        # On the edge: the triangle whose inward normal (sgn a, sgn b) is lexicographically
        # positive owns the sample (as if it were nudged by (1, tiny)).
        na, nb = sgn * sa, sgn * sb
        tie_ok = (na > 0) | ((na == 0) & (nb > 0))
        inside = inside & ((e > 0) | ((e == 0) & tie_ok))
        lam.append(e)
    inv_area = 1.0 / jnp.where(area != 0, jnp.abs(area), 1.0)
    zs = z[slot]
    depth_ndc = (lam[0] * zs[:, 0:1] + lam[1] * zs[:, 1:2] + lam[2] * zs[:, 2:3]) * inv_area[slot][
        :, None
    ]
    depth = 0.5 * depth_ndc + 0.5
    inside = inside & (depth <= 1)
    pix = jnp.where(inside, py * w + px, h * w)  # h * w: the discard bin
    zbuf = (
        jnp.full((h * w + 1,), jnp.inf, depth.dtype)
        .at[pix.reshape(-1)]
        .min(jnp.where(inside, depth, jnp.inf).reshape(-1))
    )
    win = inside & (depth == zbuf[pix])
    ids = (
        jnp.full((h * w + 1,), -1, jnp.int32)
        .at[pix.reshape(-1)]
        .max(jnp.where(win, slot[:, None], -1).reshape(-1))
    )
    overflow = total > max_tile_pairs
    return ids[:-1].reshape(h, w), overflow, (sub_v, sub_b, owner)


def rasterize(
    clip_positions: Float[ArrayLike, "V 4"],
    faces: Int[ArrayLike, "F 3"],
    resolution: tuple[int, int],
    *,
    cull_backfaces: bool = False,
    max_tile_pairs: int | None = None,
    clip_distance: Float[ArrayLike, " V"] | None = None,
) -> Fragments:
    """Rasterize triangles given in clip space into an ``(H, W)`` image (row 0 at the top).

    ``clip_positions`` are the vertices after the world-to-clip transform (``[V, 4]``, before
    the perspective divide); ``faces`` index them (``[F, 3]``).  ``cull_backfaces`` drops
    triangles whose corners run clockwise in NDC (GL's default front face is counter-clockwise).
    Triangles crossing the near plane are clipped; fragments beyond the far plane are dropped.

    ``max_tile_pairs`` is the static capacity of the (triangle, 4 x 4 tile) work list; by
    default it is the exact count for concrete inputs (rounded up to 1/8 of its power of two,
    so similar scenes share a compiled program) and ``8 F + 4 (tiles in the image)`` under
    ``jit`` (pass it explicitly there for large triangles).  If a scene needs
    more, the call fails (``equinox.error_if``) asking for a larger value.
    """
    pos, f = _check_inputs(clip_positions, faces, resolution)
    resolution = check_resolution(resolution)
    if clip_distance is not None:
        clip_distance = jnp.asarray(clip_distance)
        if clip_distance.shape != (pos.shape[0],):
            raise ValueError(
                f"clip_distance must have shape [V] = [{pos.shape[0]}]; "
                f"got {tuple(clip_distance.shape)}"
            )
    if max_tile_pairs is None:
        max_tile_pairs = _default_capacity(pos, f, resolution, bool(cull_backfaces), clip_distance)
    elif not isinstance(max_tile_pairs, int) or max_tile_pairs < 1:
        raise ValueError(f"max_tile_pairs must be a positive int; got {max_tile_pairs!r}")
    ids_slot, overflow, (_, sub_b, owner) = _rasterize(
        pos, f, resolution, bool(cull_backfaces), int(max_tile_pairs), clip_distance
    )
    ids_slot = eqx.error_if(
        ids_slot,
        overflow,
        "rasterize: more (triangle, tile) pairs than max_tile_pairs; pass a larger value",
    )
    return _fragments(pos, f, ids_slot, sub_b, owner, resolution)


def _default_capacity(pos, faces, resolution, cull_backfaces=False, clip_distance=None) -> int:
    h, w = resolution
    tiles = math.ceil(h / TILE) * math.ceil(w / TILE)
    if is_traced(pos) or is_traced(faces) or is_traced(clip_distance):
        return 8 * faces.shape[0] + 4 * tiles
    # The exact count, from the same set-up code; rounded up (to 1/8 of its power of two) so
    # that similar scenes share a compiled program.
    need = max(int(_pair_total(pos, faces, resolution, cull_backfaces, clip_distance)), 1)
    step = max(1024, 1 << max(0, need.bit_length() - 4))
    return -(-need // step) * step


def _fragments(pos, faces, ids_slot, sub_b, owner, resolution) -> Fragments:
    """Differentiable barycentrics and depth of the winning triangles.

    Per triangle slot (differentiable in ``pos``): the sub-triangle's corners in clip space
    (combinations of the original corners), their screen positions, and the screen-space
    barycentric planes ``lam_k(x, y) = A_k x + B_k y + C_k``; per pixel one gather of them.
    """
    h, w = resolution
    covered = ids_slot >= 0
    slot = jnp.where(covered, ids_slot, 0)
    tri_id = jnp.where(covered, owner[slot], -1)
    n_slots = sub_b.shape[0]
    tri = pos[faces[owner[jnp.arange(n_slots)]]]  # [S, 3, 4]
    sub = jnp.einsum("skj,sjc->skc", sub_b, tri)
    wc = sub[..., 3]
    ok = jnp.all(wc > 0, -1, keepdims=True)
    safe_w = jnp.where(ok, wc, 1.0)
    sx = (sub[..., 0] / safe_w + 1) * (0.5 * w)
    sy = (1 - sub[..., 1] / safe_w) * (0.5 * h)
    # lam_k = ex_k (y - sy_i) - ey_k (x - sx_i) / (2 area), as gradients (A_k, B_k) about
    # corner 0: lam = e_k0 + A_k (x - sx_0) + B_k (y - sy_0), which does not cancel digits the
    # way an absolute plane constant would.
    grads = []
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        ex, ey = sx[:, j] - sx[:, i], sy[:, j] - sy[:, i]
        grads.append(jnp.stack([-ey, ex], -1))
    grads = jnp.stack(grads, 1)  # [S, 3, 2]
    e1x, e1y = sx[:, 1] - sx[:, 0], sy[:, 1] - sy[:, 0]
    e2x, e2y = sx[:, 2] - sx[:, 0], sy[:, 2] - sy[:, 0]
    area = e1x * e2y - e1y * e2x  # = lam_0's numerator at corner 0
    grads = grads / jnp.where(area != 0, area, 1.0)[:, None, None]
    z_ndc = sub[..., 2] / safe_w
    per_slot = jnp.concatenate(
        [
            grads.reshape(n_slots, 6),
            sx[:, :1],
            sy[:, :1],
            z_ndc,
            1.0 / safe_w,
            sub_b.reshape(n_slots, 9),
        ],
        axis=1,
    )
    g = per_slot[slot]  # [H, W, 23]
    rows = jnp.arange(h, dtype=pos.dtype) + 0.5
    cy, cx = jnp.meshgrid(rows, jnp.arange(w, dtype=pos.dtype) + 0.5, indexing="ij")
    gr = g[..., :6].reshape(h, w, 3, 2)
    dx, dy = (cx - g[..., 6])[..., None], (cy - g[..., 7])[..., None]
    lam = gr[..., 0] * dx + gr[..., 1] * dy + jnp.asarray([1.0, 0.0, 0.0], pos.dtype)
    z = g[..., 8:11]
    depth_ndc = (
        z[..., 0] + lam[..., 1] * (z[..., 1] - z[..., 0]) + lam[..., 2] * (z[..., 2] - z[..., 0])
    )
    # Perspective correction, then back to the original triangle's corners.
    pc = lam * g[..., 11:14]
    norm = jnp.sum(pc, -1, keepdims=True)
    pc = pc / jnp.where(covered[..., None] & (norm != 0), norm, 1.0)
    cb = g[..., 14:].reshape(h, w, 3, 3)
    bary = pc[..., 0:1] * cb[..., 0, :] + pc[..., 1:2] * cb[..., 1, :]
    bary = bary + pc[..., 2:3] * cb[..., 2, :]
    bary = jnp.where(covered[..., None], bary, 0.0)
    depth = jnp.where(covered, 0.5 * depth_ndc + 0.5, 1.0)
    return Fragments(tri_id, bary, depth)
