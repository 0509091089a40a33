r"""Visibility: which triangle covers each pixel, and where (the discrete half of rendering).

Pipeline (all static shapes, one ``jit``):

1. **Clip** each triangle in clip space, as GL does, to the half-spaces that bound what can be
   seen: the near plane ``z >= -w``, the user's ``clip_distance >= 0`` if given, and three
   *guard planes* ``beta w - c_k x - s_k y - z >= 0`` (directions ``(c_k, s_k)`` 120 degrees
   apart, ``beta >= 3``).  The guard planes contain GL's whole view volume
   ``-w <= x, y, z <= w`` (so they never cut a visible point) and, with the near plane, leave
   only points with ``w > 0`` and ``|x / w|, |y / w| <= 2 (beta + 1)``: after clipping every
   vertex projects to a finite screen point, and the rest of GL's volume (``x``, ``y`` within
   the viewport, ``z <= w``) is tested per pixel, which is exact once ``w > 0``.  Points with
   ``w <= 0`` (at or behind the eye) are thus never drawn, and a triangle reaching ``w = 0`` is
   drawn where GL draws it, up to the screen edge.  A triangle cut by one plane becomes at most
   two (two *slots* per triangle); the rare triangle cut by several planes is clipped as a
   polygon (Sutherland-Hodgman, up to ``3 + P`` corners for ``P`` planes, then a fan) into a
   compacted list of ``max_clipped_triangles`` entries.  A vertex made on an edge is computed
   with the edge's endpoints in a canonical order, so the triangles sharing that edge make
   bitwise the same vertex.  Clipping only decides coverage: barycentrics and depth (step 5)
   come from the original triangle.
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
   *differentiably* from its clip positions in homogeneous form (exact for corners at any
   ``w``; the triangle id itself is piecewise constant).

Depth is ``(z_ndc + 1) / 2`` in [0, 1] (``glDepthRange(0, 1)``); fragments beyond the far
plane are dropped.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .. import _programs
from .._validate import check_memory, is_traced
from ._checks import _check_capacity, _check_inputs
from ._clip import _clip_one, _clip_polygon, _edges, _plane_values, _planes, _screen

__all__ = ["Fragments", "capacities", "rasterize"]

TILE = 4
SUBPIXEL = 256.0  # vertex positions snap to 1/256 pixel, as GL rasterizers' 8 subpixel bits
_KEY = 8  # > the most slots of one triangle (2 + a fan of up to 6)
# Under a trace the number of triangles that several planes cut is unknown: this many (or F).
TRACED_MAX_CLIPPED = 1024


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


def _classify(pos, faces, shape, clip_distance, checked_faces=True):
    """Each triangle's corners ``[F, 3, D]`` (clip position, then the user clip distance if
    any; no gradient), the clip planes' values there ``[F, 3, P]``, and which triangles are
    drawn whole or cut by one plane (``simple``) or cut by several (``multi``)."""
    n_v = pos.shape[0]
    planes = _planes(shape, clip_distance is not None)
    vdata = pos
    if clip_distance is not None:
        vdata = jnp.concatenate([pos, clip_distance.astype(pos.dtype)[:, None]], axis=1)
    tri = jax.lax.stop_gradient(vdata[faces])
    d = _plane_values(tri, planes)
    inside = d >= 0
    cut = ~jnp.all(inside, axis=1)  # [F, P]: the plane has a corner outside
    # Not drawn: a plane with every corner outside, or (under a trace, where indices are not
    # checked) an index out of range.  (Not computed for checked faces: were they a constant
    # of a caller's jit, XLA would spend seconds folding it.)
    gone = jnp.any(jnp.all(~inside, axis=1), -1)
    if not checked_faces:
        gone = gone | ~jnp.all((faces >= 0) & (faces < n_v), -1)
    n_cut = jnp.sum(cut, -1)
    return tri, d, planes, ~gone & (n_cut <= 1), ~gone & (n_cut >= 2), cut


def _setup(pos, faces, shape, cull_backfaces, clip_distance, max_clipped, checked_faces):
    """Clipping, screen set-up, bounding boxes and tile counts of every triangle slot."""
    h, w = shape
    f = faces.shape[0]
    tri, d, planes, simple, multi, cut = _classify(pos, faces, shape, clip_distance, checked_faces)
    # Cut by at most one plane: that plane (or, uncut, the near plane: the whole triangle).
    k_sel = jnp.argmax(cut, axis=-1)
    d_sel = jnp.take_along_axis(d, k_sel[:, None, None], axis=2)[..., 0]
    sub_v, sub_ok = _clip_one(tri, d_sel)
    dim = tri.shape[-1]
    sub_v = sub_v.reshape(2 * f, 3, dim)
    sub_ok = (sub_ok & simple[:, None]).reshape(2 * f)
    owner = jnp.repeat(jnp.arange(f, dtype=jnp.int32), 2)
    # Each slot's key: its triangle, then its place among that triangle's slots (0 and 1 for
    # the two slots of a triangle cut by at most one plane, 2, 3, ... for a fan).
    slot_key = owner * _KEY + jnp.tile(jnp.arange(2, dtype=jnp.int32), f)
    n_multi = jnp.sum(multi)
    multi_slot = jnp.zeros((f,), jnp.int32)  # a polygon-clipped triangle's first fan slot
    if max_clipped > 0:
        # Cut by several planes: compacted, clipped as polygons, fanned.
        idx = jnp.nonzero(multi, size=max_clipped, fill_value=0)[0].astype(jnp.int32)
        fan_v, fan_ok = _clip_polygon(tri[idx], planes)
        per = fan_v.shape[1]
        live = jnp.arange(max_clipped) < n_multi
        fan_ok = fan_ok & live[:, None]
        first = 2 * f + per * jnp.arange(max_clipped, dtype=jnp.int32)
        multi_slot = multi_slot.at[jnp.where(live, idx, f)].set(first, mode="drop")
        sub_v = jnp.concatenate([sub_v, fan_v.reshape(-1, 3, dim)])
        sub_ok = jnp.concatenate([sub_ok, fan_ok.reshape(-1)])
        owner = jnp.concatenate([owner, jnp.repeat(idx, per)])
        local = 2 + jnp.tile(jnp.arange(per, dtype=jnp.int32), max_clipped)
        slot_key = jnp.concatenate([slot_key, jnp.repeat(idx, per) * _KEY + local])

    x, y, z, wc = _screen(sub_v, h, w)
    x = jnp.round(x * SUBPIXEL) / SUBPIXEL
    y = jnp.round(y * SUBPIXEL) / SUBPIXEL
    edges = _edges(x, y)
    # Signed doubled area from the canonical edge 0 evaluated at corner 0 (consistent with the
    # per-pixel tests): < 0 means the corners run clockwise on screen (y down), i.e.
    # counter-clockwise in NDC (y up): front-facing in GL's default convention.
    a0, b0, ex0, ey0, s0 = edges[0]
    area = s0 * (a0 * (x[:, 0] - ex0) + b0 * (y[:, 0] - ey0))
    orient = jnp.where(area < 0, -1.0, 1.0)
    # Every corner in front of the eye (w > 0; clipping guarantees it except for a triangle
    # through the clip-space origin, which has no area on screen) and finite on screen.
    ok = sub_ok & jnp.all(wc > 0, -1) & (area != 0)
    ok = ok & jnp.all(jnp.isfinite(x) & jnp.isfinite(y), -1) & jnp.isfinite(area)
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
        clip_overflow=n_multi > max_clipped,
        slot_key=slot_key,
        multi_slot=multi_slot,
    )


@_programs.jit
def _multi_count(pos, faces, shape, clip_distance=None):
    return jnp.sum(_classify(pos, faces, shape, clip_distance)[4])


@_programs.jit
def _pair_total(pos, faces, shape, cull_backfaces, clip_distance, max_clipped):
    st = _setup(pos, faces, shape, cull_backfaces, clip_distance, max_clipped, True)
    return st["total"]


@_programs.jit
def _rasterize(
    pos,
    faces,
    shape,
    cull_backfaces,
    max_tile_pairs,
    clip_distance,
    max_clipped,
    checked_faces=True,
):
    h, w = shape
    st = _setup(pos, faces, shape, cull_backfaces, clip_distance, max_clipped, checked_faces)
    owner = st["owner"]
    x, y, z, edges, area, orient = st["x"], st["y"], st["z"], st["edges"], st["area"], st["orient"]
    tx0, ty0, ntx, counts, total = st["tx0"], st["ty0"], st["ntx"], st["counts"], st["total"]
    n_slots = counts.shape[0]
    slot_key, multi_slot = st["slot_key"], st["multi_slot"]

    # (triangle, tile) pairs: a static-capacity expansion.
    slot = jnp.repeat(
        jnp.arange(n_slots, dtype=jnp.int32), counts, total_repeat_length=max_tile_pairs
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
    # Equal depths: the higher triangle id, through a key ordered by owner first (the slots of
    # polygon-clipped triangles come after all others; sub-triangles of one triangle do not
    # overlap).
    key = (
        jnp.full((h * w + 1,), -1, jnp.int32)
        .at[pix.reshape(-1)]
        .max(jnp.where(win, slot_key[slot][:, None], -1).reshape(-1))
    )[:-1]
    owner_id, local = key // _KEY, key % _KEY
    first = jnp.where(local < 2, 2 * owner_id, multi_slot[jnp.maximum(owner_id, 0)] - 2)
    ids = jnp.where(key >= 0, first + local, -1)
    overflow = total > max_tile_pairs
    return ids.reshape(h, w), overflow, st["clip_overflow"], owner


# Working-set estimate (bytes), from XLA's buffer plans on CPU (200k triangles at 512^2 with
# 360k tile pairs plan 142 MB of temporaries): per triangle slot, per (triangle, tile) pair,
# per pixel (z-buffer, ids, the per-pixel gather of slot data and the Fragments).
_BYTES_PER_SLOT, _BYTES_PER_PAIR, _BYTES_PER_PIXEL = 160, 128, 192


def _check_raster_memory(n_faces, shape, max_tile_pairs=0, max_clipped=0, extra=0, what=""):
    h, w = shape
    slots = 2 * n_faces + max_clipped * 6
    need = _BYTES_PER_SLOT * slots + _BYTES_PER_PAIR * max_tile_pairs
    need += _BYTES_PER_PIXEL * h * w + extra
    desc = what or f"rasterizing {n_faces} triangles at {h} x {w} pixels"
    if max_tile_pairs:
        desc += f" ({max_tile_pairs} triangle-tile pairs)"
    hint = "use a smaller image shape or split the mesh"
    if max_tile_pairs:
        hint += " (or pass smaller max_tile_pairs / max_clipped_triangles)"
    check_memory(need, desc, hint=hint)


def rasterize(
    clip_positions: Float[ArrayLike, "V 4"],
    faces: Int[ArrayLike, "F 3"],
    shape: tuple[int, int],
    *,
    cull_backfaces: bool = False,
    max_tile_pairs: int | None = None,
    clip_distance: Float[ArrayLike, " V"] | None = None,
    max_clipped_triangles: int | None = None,
) -> Fragments:
    """Rasterize triangles given in clip space into an ``(H, W)`` image (row 0 at the top).

    ``clip_positions`` are the vertices after the world-to-clip transform (``[V, 4]``, before
    the perspective divide); ``faces`` index them (``[F, 3]``).  What is drawn is what GL draws:
    the points of each triangle (clip-space convex combinations of its corners) inside the
    view volume ``-w <= x, y, z <= w`` (so none with ``w <= 0``), and with ``clip_distance``
    (``[V]``, interpolated linearly in clip space like ``gl_ClipDistance``) also
    ``clip_distance >= 0``.  Triangles are clipped geometrically to the near plane, the clip
    distance and guard planes around the view volume (see the module docstring), and tested per
    pixel against the viewport and the far plane.  ``cull_backfaces`` drops triangles whose
    corners run clockwise in NDC (GL's default front face is counter-clockwise).

    ``max_tile_pairs`` is the static capacity of the (triangle, 4 x 4 tile) work list; by
    default it is the exact count for concrete inputs (rounded up to 1/8 of its power of two,
    so similar scenes share a compiled program) and ``8 F + 4 (tiles in the image)`` under
    ``jit`` (pass it explicitly there for large triangles).  ``max_clipped_triangles`` is the
    static capacity of the list of triangles that two or more clip planes cut (rare: a triangle
    crossing the near plane far outside the view, or with corners at ``w <= 0`` beyond the
    far plane); by default the exact count (rounded up) for concrete inputs, and
    ``min(F, 1024)`` under ``jit``.  If a scene needs more than either capacity, the call
    fails naming the argument to raise (``ValueError``; under ``jit``, ``equinox.error_if``).

    **Raises** (concrete arguments) ``TypeError`` for non-numeric or non-floating positions,
    non-integer faces or a non-numeric clip distance; ``ValueError`` for wrong shapes, empty
    inputs, NaN or Inf (also a float64 value beyond float32's range when JAX stores float32),
    a face index outside ``[0, V)``, a bad shape or capacity; and
    :class:`~fresnelfit._validate.RequestTooLargeError` (a ``ValueError``) when the estimated
    memory exceeds the machine's, before allocating.  **Under** ``jit``/``vmap``/``grad`` only
    shapes (and the memory estimate) are checked: a triangle with a non-finite corner or an
    index outside ``[0, V)`` is not drawn.
    """
    pos, f, shape, clip_distance = _check_inputs(clip_positions, faces, shape, clip_distance)
    h, w = shape
    n_faces = f.shape[0]
    _check_raster_memory(n_faces, shape)
    if h * w >= 2**31 - 1:  # pixel indices are int32
        raise ValueError(f"shape must have fewer than 2^31 pixels; got {h} x {w}")
    if n_faces * _KEY >= 2**31:  # slot keys are int32
        raise ValueError(f"faces must number fewer than 2^28; got {n_faces}")
    if max_clipped_triangles is None:
        max_clipped = _default_clipped(pos, f, shape, clip_distance)
    else:
        max_clipped = _check_capacity(max_clipped_triangles, "max_clipped_triangles", 0)
    if max_tile_pairs is None:
        max_tile_pairs = _default_capacity(
            pos, f, shape, bool(cull_backfaces), clip_distance, max_clipped
        )
    else:
        max_tile_pairs = _check_capacity(max_tile_pairs, "max_tile_pairs", 1)
    _check_raster_memory(n_faces, shape, max_tile_pairs, max_clipped)
    for value, name in ((max_tile_pairs, "max_tile_pairs"), (max_clipped, "max_clipped_triangles")):
        if value >= 2**31:  # indexed with int32
            raise ValueError(f"{name} must be below 2^31; got {value}")
    ids_slot, overflow, clip_overflow, owner = _rasterize(
        pos,
        f,
        shape,
        bool(cull_backfaces),
        max_tile_pairs,
        clip_distance,
        max_clipped,
        not is_traced(faces),  # concrete faces were checked: indices in range
    )
    ids_slot = _fail_if(
        ids_slot,
        clip_overflow,
        "rasterize: more triangles cut by several clip planes than max_clipped_triangles; "
        "pass a larger value",
    )
    ids_slot = _fail_if(
        ids_slot,
        overflow,
        "rasterize: more (triangle, tile) pairs than max_tile_pairs; pass a larger value",
    )
    return _fragments(pos, f, ids_slot, owner, shape)


def _fail_if(x: jax.Array, flag: jax.Array, message: str) -> jax.Array:
    """``ValueError(message)`` now if the concrete ``flag`` is set; a traced one fails the
    compiled call (``equinox.error_if``)."""
    if is_traced(flag):
        return eqx.error_if(x, flag, message)
    if bool(flag):
        raise ValueError(message)
    return x


def capacities(
    clip_positions: Float[ArrayLike, "*views V 4"],
    faces: Int[ArrayLike, "F 3"],
    shape: tuple[int, int],
    *,
    cull_backfaces: bool = False,
    clip_distance: Float[ArrayLike, "*views V"] | None = None,
) -> tuple[int, int]:
    """``(max_tile_pairs, max_clipped_triangles)``: the static capacities :func:`rasterize`
    chooses by default for these inputs (their exact needs, rounded up; the ``jit`` defaults
    for traced inputs).  ``clip_positions`` ``[N, V, 4]`` (and ``clip_distance`` ``[N, V]``)
    are ``N`` views of one mesh: the capacities are then the largest any view needs, so that
    the views rasterized with them share one compiled rasterizer instead of compiling one per
    capacity (as :func:`fresnelfit.render.render_cube` does).  Arguments and errors as for
    :func:`rasterize`."""
    views = clip_positions if np.ndim(clip_positions) == 3 else [clip_positions]
    if clip_distance is None:
        distances = [None] * len(views)
    else:
        distances = clip_distance if np.ndim(clip_distance) == 2 else [clip_distance]
    if len(distances) != len(views):
        raise ValueError(
            f"clip_distance must give one row per view ({len(views)}); got {len(distances)}"
        )
    checked = [_check_inputs(v, faces, shape, d) for v, d in zip(views, distances, strict=True)]
    clipped = max(_default_clipped(p, f, r, d) for p, f, r, d in checked)
    pairs = max(
        _default_capacity(p, f, r, bool(cull_backfaces), d, clipped) for p, f, r, d in checked
    )
    return pairs, clipped


def _round_up(need: int) -> int:
    """Rounded up to 1/8 of its power of two (at least 1024), so similar scenes share a
    compiled program."""
    step = max(1024, 1 << max(0, need.bit_length() - 4))
    return -(-need // step) * step


def _count_now(fn, *args) -> int:
    """``int(fn(*args))`` for a jitted counting ``fn`` of concrete inputs: one compiled call.
    Inside a caller's trace the call would be staged out (a tracer), so there it is evaluated
    under ``ensure_compile_time_eval``, where its operations run (and compile) one by one."""
    out = fn(*args)
    if isinstance(out, jax.core.Tracer):  # concrete inputs inside a caller's jit
        with jax.ensure_compile_time_eval():
            out = fn(*args)
    return int(out)


def _default_clipped(pos, faces, shape, clip_distance=None) -> int:
    if is_traced(pos) or is_traced(faces) or is_traced(clip_distance):
        return min(faces.shape[0], TRACED_MAX_CLIPPED)
    need = _count_now(_multi_count, pos, faces, shape, clip_distance)
    return 0 if need == 0 else min(-(-need // 16) * 16, faces.shape[0])


def _default_capacity(
    pos, faces, shape, cull_backfaces=False, clip_distance=None, max_clipped=None
) -> int:
    h, w = shape
    tiles = math.ceil(h / TILE) * math.ceil(w / TILE)
    if is_traced(pos) or is_traced(faces) or is_traced(clip_distance):
        return 8 * faces.shape[0] + 4 * tiles
    if max_clipped is None:
        max_clipped = _default_clipped(pos, faces, shape, clip_distance)
    # The exact count, from the same set-up code, rounded up.
    need = _count_now(_pair_total, pos, faces, shape, cull_backfaces, clip_distance, max_clipped)
    return _round_up(max(need, 1))


@_programs.jit
def _fragments(pos, faces, ids_slot, owner, shape) -> Fragments:
    """Differentiable barycentrics and depth of the winning triangles (one compiled program:
    called eagerly, its few dozen operations would each be compiled, or loaded, on their own).

    Computed from the *original* triangle's clip coordinates (however it was clipped), in
    homogeneous form: with columns ``c_i = (x_i, y_i, w_i)`` and ``u = (x_ndc, y_ndc, 1)`` of
    the pixel centre, the perspective-correct barycentrics are ``e_i / sum(e)`` with
    ``e_i = det[c_j, c_k, u]`` (``j, k`` the other two corners).  ``e_i`` is evaluated about
    the projection of ``c_j`` or ``c_k`` (the one with the larger ``w``, where it vanishes), as
    ``A (x - x_r) + B (y - y_r)`` in pixels, so no absolute plane constant cancels digits, and
    no division by a small ``w`` (a corner near or behind the eye) amplifies rounding.  The
    depth is ``(b . z) / (b . w)``.  Per triangle one row of coefficients, per pixel one gather.
    """
    h, w = shape
    covered = ids_slot >= 0
    slot = jnp.where(covered, ids_slot, 0)
    tri_id = jnp.where(covered, owner[slot], -1)
    tri = pos[faces]  # [F, 3, 4]
    xs, ys, zs, ws = (tri[..., c] for c in range(4))
    rows = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        a = ys[:, j] * ws[:, k] - ys[:, k] * ws[:, j]  # d e_i / d x_ndc
        b = xs[:, k] * ws[:, j] - xs[:, j] * ws[:, k]  # d e_i / d y_ndc
        use_j = jax.lax.stop_gradient(ws[:, j] >= ws[:, k])
        wr = jnp.where(use_j, ws[:, j], ws[:, k])
        ok = wr > 0
        wr = jnp.where(ok, wr, 1.0)
        xr = jnp.where(ok, jnp.where(use_j, xs[:, j], xs[:, k]) / wr, 0.0)
        yr = jnp.where(ok, jnp.where(use_j, ys[:, j], ys[:, k]) / wr, 0.0)
        # Without a corner in front of the eye: about the image centre, with e_i's value there.
        const = jnp.where(ok, 0.0, xs[:, j] * ys[:, k] - xs[:, k] * ys[:, j])
        rows += [a * (2.0 / w), b * (-2.0 / h), (xr + 1) * (0.5 * w), (1 - yr) * (0.5 * h), const]
    per_tri = jnp.concatenate([jnp.stack(rows, 1), zs, ws], axis=1)  # [F, 21]
    g = per_tri[jnp.where(covered, tri_id, 0)]  # [H, W, 21]
    cy, cx = jnp.meshgrid(
        jnp.arange(h, dtype=pos.dtype) + 0.5, jnp.arange(w, dtype=pos.dtype) + 0.5, indexing="ij"
    )
    e = [
        g[..., 5 * i] * (cx - g[..., 5 * i + 2])
        + g[..., 5 * i + 1] * (cy - g[..., 5 * i + 3])
        + g[..., 5 * i + 4]
        for i in range(3)
    ]
    e = jnp.stack(e, -1)
    total = jnp.sum(e, -1, keepdims=True)
    bary = e / jnp.where(covered[..., None] & (total != 0), total, 1.0)
    bary = jnp.where(covered[..., None], bary, 0.0)
    z, wv = g[..., 15:18], g[..., 18:21]
    w_p = jnp.sum(bary * wv, -1)
    depth_ndc = jnp.sum(bary * z, -1) / jnp.where(covered & (w_p != 0), w_p, 1.0)
    depth = jnp.where(covered, 0.5 * depth_ndc + 0.5, 1.0)
    return Fragments(tri_id, bary, depth)
