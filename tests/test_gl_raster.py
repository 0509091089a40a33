"""GL mesh rasterization (fresnelfit.gl.raster) against fresnelfit's JAX rasterizer and against
independent float64 references.

The same clip-space vertices go to both rasterizers.  GL samples at pixel centres with its own
fill rule and snaps vertices to its own subpixel grid (8 bits on llvmpipe), so pixels whose
centre lies (within rounding) on an edge may go to a different triangle; everything else must
agree to float32 rounding.  Measured on llvmpipe (Mesa 22.3, LLVM 15) for the UV sphere
``uv_sphere(64, 128)`` (16 128 triangles) seen from (0.3, 0.4, 3) with a 40 degree field of
view, at 128 x 128 and 96 x 160:

* coverage: identical (IoU 1.0; the issue's bound is 0.999), and the covering triangle is the
  same at every covered pixel;
* normals (both normalized): at most 1.1e-5 rad (6e-4 degrees) apart, float32 rounding of the
  perspective-correct barycentrics (see ``test_sphere_matches_fresnelfit_raster``);
* depth: GL's is within 1.3e-7 (2 ulps) of a float64 evaluation of the triangle's depth plane
  at the pixel centre and fresnelfit's within 1.4e-7 (``(b . z) / (b . w)`` from its
  homogeneous barycentrics), so they agree to a few 1e-7.

Corners at or behind ``w = 0``, triangles outside the view volume and the clip distance are
compared with GL and a float64 reference in ``tests/test_raster_clip.py``.

The fresnelfit side is compiled once per resolution (about 7 s each on 2 cores): every scene
at 128 x 128 is padded with degenerate triangles (dropped by both rasterizers) to the sphere's
vertex and face counts and uses the same ``max_tile_pairs``, so it reuses the sphere's
compiled program.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from fresnelfit import mesh, raster
from fresnelfit.camera import Camera
from fresnelfit.gl import GLError, _gl
from fresnelfit.gl import raster as glr

SPHERE = mesh.uv_sphere(64, 128)
SPHERE_V = SPHERE.vertices.shape[0]  # 8066
SPHERE_F = SPHERE.faces.shape[0]  # 16128
# Tile pairs for every scene here (the sphere needs 24 012 at 128 x 128): one static capacity,
# so that all scenes of one resolution share the compiled rasterizer.
CAPACITY = 1 << 15
EYE = (0.3, 0.4, 3.0)
FOV = math.radians(40)

# Normals where both rasterizers chose the same triangle: both blend the same float32 vertex
# normals with perspective-correct barycentrics computed in float32, which differ by a few
# ulps; measured at most 1.1e-5 rad (6e-4 degrees) with both normalized.  1e-4 rad leaves a
# factor of 7 for other drivers' rounding.
NORMAL_ANGLE_SAME = 1e-4
# Where the triangles differ (none on llvmpipe) they are neighbours sharing the edge the pixel
# centre lies on (within 1/256 pixel): both interpolants equal the edge's normal there, so the
# angle is at most about the angle between neighbouring vertex normals, 2 pi / 128 = 0.05 rad.
NORMAL_ANGLE_OTHER = 0.05


def camera(resolution, eye=EYE, target=(0.0, 0.0, 0.0), fov=FOV):
    h, w = resolution
    return Camera.look_at(eye, target, fov_y=fov, aspect=w / h, near=0.1, far=100.0)


def padded(clip, faces):
    """``clip`` and ``faces`` padded to the sphere's sizes with a degenerate triangle repeated."""
    clip, faces = np.asarray(clip, np.float32), np.asarray(faces, np.int32)
    extra_v, extra_f = SPHERE_V - len(clip), SPHERE_F - len(faces)
    assert extra_v >= 1 and extra_f >= 0
    pad_v = np.tile(np.float32([0, 0, 0, 1]), (extra_v, 1))
    pad_f = np.full((extra_f, 3), len(clip), np.int32)
    return np.concatenate([clip, pad_v]), np.concatenate([faces, pad_f])


def jax_render(clip, faces, attributes, resolution):
    """fresnelfit.raster: (coverage, attributes, depth, triangle_id) as NumPy, for the real
    vertices and faces (padding removed)."""
    n_v, n_f = len(clip), len(faces)
    pc, pf = (clip, faces) if n_f == SPHERE_F else padded(clip, faces)
    attr = np.zeros((len(pc), attributes.shape[1]), np.float32)
    attr[:n_v] = attributes
    fr = raster.rasterize(pc, pf, resolution, max_tile_pairs=CAPACITY)
    out = np.asarray(raster.interpolate(attr, fr, pf))
    ids = np.asarray(fr.triangle_id)
    assert ids.max() < n_f  # no padding triangle drawn
    return ids >= 0, out, np.asarray(fr.depth), ids


def angle(a, b):
    """Angle (radians) between vectors ``[..., 3]``, accurate near 0 (atan2 form, float64)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def inner_distance(mask):
    """For each pixel, the chessboard distance to the nearest pixel outside ``mask`` (0 outside)."""
    dist = np.zeros(mask.shape, int)
    cur = mask.copy()
    k = 0
    while cur.any():
        k += 1
        dist[cur] = k
        p = np.pad(cur, 1)
        cur = cur & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
        cur &= p[:-2, :-2] & p[:-2, 2:] & p[2:, :-2] & p[2:, 2:]
    return dist


def screen64(clip, resolution):
    """Float64 screen x, y (row 0 at the top) and window depth of clip points ``[..., 4]``."""
    h, w = resolution
    c = np.asarray(clip, np.float64)
    x = (c[..., 0] / c[..., 3] + 1) * (w / 2)
    y = (1 - c[..., 1] / c[..., 3]) * (h / 2)
    return x, y, 0.5 * c[..., 2] / c[..., 3] + 0.5


def plane_depth64(clip, faces, ids, resolution):
    """Float64 depth at each pixel centre on the plane of its triangle ``ids`` (>= 0)."""
    ii, jj = np.nonzero(ids >= 0)
    x, y, z = screen64(np.asarray(clip)[np.asarray(faces)[ids[ii, jj]]], resolution)
    px, py = jj + 0.5, ii + 0.5

    def cross(ax, ay, bx, by, cx, cy):
        return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)

    area = cross(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])
    l0 = cross(px, py, x[:, 1], y[:, 1], x[:, 2], y[:, 2]) / area
    l1 = cross(x[:, 0], y[:, 0], px, py, x[:, 2], y[:, 2]) / area
    out = np.full(ids.shape, np.nan)
    out[ii, jj] = l0 * z[:, 0] + l1 * z[:, 1] + (1 - l0 - l1) * z[:, 2]
    return out


# ``ctx``: the module-scoped headless GL context fixture of tests/conftest.py.


# --------------------------------------------------------------------------------------------
# The UV sphere: GL against fresnelfit.raster


@pytest.mark.gl
@pytest.mark.parametrize("resolution", [(128, 128), (96, 160)], ids=["128x128", "96x160"])
def test_sphere_matches_fresnelfit_raster(ctx, resolution):
    v, f = np.asarray(SPHERE.vertices), np.asarray(SPHERE.faces)
    n = np.asarray(SPHERE.normals, np.float32)
    clip = np.asarray(camera(resolution).project(v), np.float32)
    cov_j, nrm_j, dep_j, ids_j = jax_render(clip, f, n, resolution)
    with glr.GLMeshRenderer(ctx, f, resolution, channels=3) as r:
        g = r.render(clip, n)
    cov_g, nrm_g, dep_g, ids_g = g
    assert cov_g.shape == resolution and nrm_g.shape == (*resolution, 3)
    assert nrm_g.dtype == np.float32 and dep_g.dtype == np.float32
    # The sphere fills a good part of the view, away from the image border.
    assert 0.2 < cov_g.mean() < 0.8 and not cov_g[0].any() and not cov_g[-1].any()

    # Coverage: the bound.
    iou = (cov_j & cov_g).sum() / (cov_j | cov_g).sum()
    assert iou >= 0.999, f"coverage IoU {iou:.5f}: {(cov_j ^ cov_g).sum()} pixels differ"
    both = cov_j & cov_g
    same = both & (ids_j == ids_g)
    assert same.sum() >= 0.999 * both.sum(), f"{(both & ~same).sum()} pixels: other triangle"

    # Normals.
    a = angle(nrm_j, nrm_g)
    assert a[same].max() <= NORMAL_ANGLE_SAME, f"max angle {a[same].max():.3g} rad"
    if (both & ~same).any():
        assert a[both & ~same].max() <= NORMAL_ANGLE_OTHER

    # Depth: both against a float64 evaluation of each triangle's depth plane at the pixel
    # centre.  GL's depth buffer is float32 (measured within 1.3e-7, 2 ulps); fresnelfit
    # divides its interpolated z by its interpolated w (measured within 1.4e-7, silhouette
    # included).  1e-6 bounds both with a wide margin, and so their difference by 2e-6.
    ref = plane_depth64(clip, f, ids_g, resolution)
    assert np.abs(dep_g - ref)[cov_g].max() <= 1e-6
    ref_j = plane_depth64(clip, f, np.where(cov_j, ids_j, -1), resolution)
    assert np.abs(dep_j - ref_j)[cov_j].max() <= 1e-6
    dd = np.abs(dep_j - dep_g)
    assert dd[same].max() <= 2e-6, f"|depth JAX - GL|: {dd[same].max()}"

    # Background: zero attributes, depth 1, id -1 (as fresnelfit's Fragments).
    assert (nrm_g[~cov_g] == 0).all() and (dep_g[~cov_g] == 1).all()
    assert (ids_g[~cov_g] == -1).all()

    # The one-shot function returns the same images.
    c1, a1, d1 = glr.render_mesh(ctx, clip, f, n, resolution)
    np.testing.assert_array_equal(c1, cov_g)
    np.testing.assert_array_equal(a1, nrm_g)
    np.testing.assert_array_equal(d1, dep_g)


# --------------------------------------------------------------------------------------------
# Overlapping triangles: the depth order decides


def overlap_scene(resolution):
    """Eye-space triangles, camera at the origin looking down -Z: A (z = -3, facing the camera),
    B tilted through A (z from -2 to -4: the winner changes along their intersection), C
    behind both (z = -5), D in front of A's corner (z = -2); attributes one-hot per triangle."""
    tris = np.array(
        [
            [[-1.5, -1.0, -3.0], [1.5, -1.0, -3.0], [0.0, 1.5, -3.0]],  # A
            [[-1.2, -0.8, -2.0], [1.2, -0.5, -4.0], [0.2, 1.2, -3.2]],  # B
            [[-2.5, -0.5, -5.0], [0.5, -1.8, -5.0], [-0.2, 1.0, -5.0]],  # C
            [[0.3, -0.6, -2.0], [0.9, -0.6, -2.0], [0.6, 0.1, -2.0]],  # D
        ]
    )
    cam = Camera.look_at((0, 0, 0), (0, 0, -1), fov_y=math.radians(60), aspect=1.0, far=50.0)
    clip = np.asarray(cam.project(tris.reshape(-1, 3)), np.float32)
    faces = np.arange(12, dtype=np.int32).reshape(4, 3)
    attrs = np.repeat(np.eye(4, dtype=np.float32), 3, axis=0)
    return clip, faces, attrs


def reference_winner(clip, faces, resolution, edge_tol=1e-3, depth_tol=1e-6):
    """Float64 nearest triangle at each pixel centre (-1: none), and an 'ambiguous' mask:
    centres within ``edge_tol`` pixels of an edge of a triangle, or whose two nearest depths
    differ by less than ``depth_tol``."""
    h, w = resolution
    py, px = np.mgrid[0:h, 0:w] + 0.5
    x, y, z = screen64(clip[faces], resolution)
    depths = np.full((len(faces), h, w), np.inf)
    ambiguous = np.zeros((h, w), bool)
    for t in range(len(faces)):
        e = []
        for k in range(3):
            i, j = (k + 1) % 3, (k + 2) % 3
            ex, ey = x[t, j] - x[t, i], y[t, j] - y[t, i]
            e.append((ex * (py - y[t, i]) - ey * (px - x[t, i])) / math.hypot(ex, ey))
        e = np.stack(e)  # signed distances in pixels, positive inside for one orientation
        inside = np.all(e > 0, 0) | np.all(e < 0, 0)
        ambiguous |= np.any(np.abs(e) < edge_tol, 0)
        area = (x[t, 1] - x[t, 0]) * (y[t, 2] - y[t, 0]) - (y[t, 1] - y[t, 0]) * (x[t, 2] - x[t, 0])
        l1 = ((px - x[t, 0]) * (y[t, 2] - y[t, 0]) - (py - y[t, 0]) * (x[t, 2] - x[t, 0])) / area
        l2 = ((x[t, 1] - x[t, 0]) * (py - y[t, 0]) - (y[t, 1] - y[t, 0]) * (px - x[t, 0])) / area
        d = (1 - l1 - l2) * z[t, 0] + l1 * z[t, 1] + l2 * z[t, 2]
        depths[t] = np.where(inside & (d >= 0) & (d <= 1), d, np.inf)
    order = np.sort(depths, 0)
    gap = np.where(
        np.isfinite(order[1]), order[1] - np.where(np.isfinite(order[0]), order[0], 0), 1
    )
    ambiguous |= gap < depth_tol
    winner = np.where(np.isfinite(order[0]), np.argmin(depths, 0), -1)
    return winner, ambiguous


@pytest.mark.gl
def test_overlapping_triangles_depth_order(ctx):
    res = (128, 128)
    clip, faces, attrs = overlap_scene(res)
    want, ambiguous = reference_winner(clip, faces, res)
    for t in range(4):  # every triangle wins somewhere
        assert ((want == t) & ~ambiguous).sum() >= 20, f"triangle {t} wins too rarely"
    assert ambiguous.mean() < 0.02
    results = []
    for order in (np.arange(4), np.arange(4)[::-1]):  # the draw order does not matter
        with glr.GLMeshRenderer(ctx, faces[order], res, channels=4) as r:
            g = r.render(clip, attrs)
        ids = np.where(g.triangle_id >= 0, order[g.triangle_id], -1)
        bad = (ids != want) & ~ambiguous
        assert not bad.any(), f"{bad.sum()} pixels: GL's nearest triangle is not the reference's"
        # The winner's (constant) attributes, to float32 rounding of the barycentrics (6e-8).
        expect = np.where(ids[..., None] >= 0, np.eye(4, dtype=np.float32)[ids], 0)
        np.testing.assert_allclose(g.attributes, expect, rtol=0, atol=1e-6)
        results.append(ids)
    assert ((results[0] != results[1]) & ~ambiguous).sum() == 0
    # fresnelfit's rasterizer agrees (exact depth ties, absent here, would be broken oppositely).
    cov_j, attr_j, dep_j, ids_j = jax_render(clip, faces, attrs, res)
    cov_g, attr_g, dep_g = glr.render_mesh(ctx, clip, faces, attrs, res)
    assert ((ids_j != results[0]) & ~ambiguous).sum() == 0
    assert (cov_j & cov_g).sum() / (cov_j | cov_g).sum() >= 0.999
    assert (ids_j == results[0]).mean() >= 0.999
    # Large triangles: measured 1.8e-7 for both depth and attributes (float32 rounding).
    both = cov_j & cov_g & (ids_j == results[0])
    assert np.abs(dep_j - dep_g)[both].max() <= 1e-5
    np.testing.assert_allclose(attr_j[both], attr_g[both], rtol=0, atol=1e-5)


@pytest.mark.gl
def test_cull_backfaces(ctx):
    res = (64, 64)
    clip, faces, attrs = overlap_scene(res)
    flipped = faces.copy()
    flipped[1] = flipped[1, ::-1]  # B clockwise in NDC
    drawn = {}
    for cull in (False, True):
        with glr.GLMeshRenderer(ctx, flipped, res, channels=4, cull_backfaces=cull) as r:
            drawn[cull] = set(np.unique(r.render(clip, attrs).triangle_id)) - {-1}
    assert drawn[False] == {0, 1, 2, 3}
    assert drawn[True] == {0, 2, 3}


# --------------------------------------------------------------------------------------------
# A ground plane extending behind the camera: clipped at the near plane


def ground_scene(resolution, n=4):
    """A 40 x 56 ground plane y = 0 (x in [-20, 20], z in [-50, 6]) as an n x n grid of
    quads; the camera at (0, 1, 0) looks ahead and down, so the rows with z > 0 lie behind it
    (w < 0) and every triangle touching them crosses the near plane."""
    xs, zs = np.linspace(-20, 20, n + 1), np.linspace(-50, 6, n + 1)
    gx, gz = np.meshgrid(xs, zs)
    pts = np.stack([gx.ravel(), np.zeros(gx.size), gz.ravel()], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, d, c], -1), np.stack([a, c, b], -1)]).reshape(-1, 3)
    cam = Camera.look_at(
        (0.0, 1.0, 0.0), (0.0, 0.3, -4.0), fov_y=math.radians(70), aspect=1.0, near=0.1
    )
    clip = np.asarray(cam.project(pts), np.float32)
    return cam, pts.astype(np.float32), clip, faces.astype(np.int32)


@pytest.mark.gl
def test_ground_plane_crossing_the_near_plane(ctx):
    res = (128, 128)
    cam, pts, clip, faces = ground_scene(res)
    crossing = (clip[faces, 3] < 0).any(1) & (clip[faces, 3] > 0).any(1)
    assert crossing.sum() >= 4  # the test is about these
    cov_j, pos_j, _, _ = jax_render(clip, faces, pts, res)
    cov_g, pos_g, dep_g = glr.render_mesh(ctx, clip, faces, pts, res)
    assert 0.3 < cov_g.mean() < 0.9
    assert cov_g[-1].all() and not cov_g[0].any()  # the ground at the bottom (row 0 = top)
    iou = (cov_j & cov_g).sum() / (cov_j | cov_g).sum()
    assert iou >= 0.999, f"coverage IoU {iou:.5f}"
    assert (dep_g[cov_g] >= 0).all() and (dep_g[cov_g] < 1).all()

    # Independent reference (float64): the ray through each pixel centre hits y = 0 at
    # eye + t d; a pixel is unambiguous when the hit test gives the same answer at the centre
    # and at the four points half a pixel away diagonally.
    t, hit, inside = ground_hits(cam, res, 0.0, 0.0)
    sure = np.ones(res, bool)
    for dx in (-0.5, 0.5):
        for dy in (-0.5, 0.5):
            sure &= ground_hits(cam, res, dx, dy)[2] == inside
    assert sure.mean() > 0.9
    assert ((cov_g != inside) & sure).sum() == 0
    assert ((cov_j != inside) & sure).sum() == 0
    # Perspective-correct interpolation of the world position, on triangles clipped at the
    # near plane (and, far to the sides, at the guard planes): within float32 rounding of the
    # hit, relative to the distance (measured 3.4e-6 for GL, 7.2e-7 for fresnelfit, whose
    # barycentrics come from the unclipped triangle; coverage identical to the hit test and to
    # each other at every pixel on llvmpipe).
    both = cov_g & cov_j & inside
    err_g = np.linalg.norm(pos_g - hit, axis=-1)[both] / t[both]
    err_j = np.linalg.norm(pos_j - hit, axis=-1)[both] / t[both]
    assert err_g.max() <= 1e-4, f"GL: max relative error {err_g.max():.3g}"
    assert err_j.max() <= 1e-4, f"fresnelfit: max relative error {err_j.max():.3g}"


def ground_hits(cam, resolution, dx, dy):
    """Float64 rays through the points (j + 1/2 + dx, i + 1/2 + dy) of every pixel: distance t
    to the plane y = 0, the hit point and whether it lies on the scene's ground rectangle."""
    h, w = resolution
    py, px = np.mgrid[0:h, 0:w] + 0.5
    ndc_x, ndc_y = 2 * (px + dx) / w - 1, 1 - 2 * (py + dy) / h
    inv = np.linalg.inv(np.asarray(cam.world_to_clip, np.float64))

    def unproject(z):
        p = np.stack([ndc_x, ndc_y, np.full_like(ndc_x, z), np.ones_like(ndc_x)], -1) @ inv.T
        return p[..., :3] / p[..., 3:]

    eye = unproject(-1.0)  # on the near plane
    d = unproject(0.0) - eye
    down = d[..., 1] < 0
    t = np.where(down, -eye[..., 1] / np.where(down, d[..., 1], -1.0), np.inf)
    hit = eye + np.where(down, t, 0.0)[..., None] * d
    t = t * np.linalg.norm(d, axis=-1) + 0.1  # distance from the camera, about
    inside = down & (np.abs(hit[..., 0]) <= 20) & (hit[..., 2] >= -50) & (hit[..., 2] <= 6)
    return t, hit, inside


# --------------------------------------------------------------------------------------------
# Conventions, API, GL state


@pytest.mark.gl
def test_row_zero_is_the_top_and_columns_left_to_right(ctx):
    # A triangle in the upper-left NDC quadrant covers only the top-left of the image.
    clip = np.float32([[-0.9, 0.1, 0, 1], [-0.1, 0.1, 0, 1], [-0.9, 0.9, 0, 1]])
    cov, attr, depth = glr.render_mesh(ctx, clip, [[0, 1, 2]], np.ones((3, 1)), (20, 30))
    rows, cols = np.nonzero(cov)
    assert rows.max() < 10 and cols.max() < 15 and cov.sum() > 20
    assert attr.shape == (20, 30, 1) and np.all(attr[cov] == 1)
    np.testing.assert_allclose(depth[cov], 0.5)
    # Pixel centres: the 8 x 12 rectangle of centres inside NDC [-0.6, 0.2] x [-0.4, 0.4].
    quad = np.float32([[-0.6, -0.4, 0, 1], [0.2, -0.4, 0, 1], [0.2, 0.4, 0, 1], [-0.6, 0.4, 0, 1]])
    cov, _, _ = glr.render_mesh(ctx, quad, [[0, 1, 2], [0, 2, 3]], np.ones((4, 1)), (20, 30))
    want = np.zeros((20, 30), bool)
    want[6:14, 6:18] = True
    np.testing.assert_array_equal(cov, want)


@pytest.mark.gl
def test_renderer_redraws_with_new_vertices(ctx):
    res = (32, 48)
    clip, faces, attrs = overlap_scene(res)
    with glr.GLMeshRenderer(ctx, faces, res, channels=4) as r:
        with pytest.raises(ValueError, match="no vertices uploaded"):
            r.draw()
        first = r.render(clip, attrs)
        moved = clip.copy()
        moved[:, 0] += 0.25 * moved[:, 3]  # shift right by 1/8 of the view
        second = r.render(moved, attrs)
        assert not np.array_equal(first.coverage, second.coverage)
        # More vertices than the faces use: new buffers, same result.
        third = r.render(np.concatenate([clip, clip]), np.concatenate([attrs, attrs]))
        for a, b in zip(first, third, strict=True):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="released"):
        r.upload(clip, attrs)
    r.release()  # idempotent
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_bad_arguments_raise(ctx):
    clip = np.float32([[-1, -1, 0, 1], [1, -1, 0, 1], [0, 1, 0, 1]])
    faces, attrs, res = np.array([[0, 1, 2]]), np.ones((3, 2), np.float32), (8, 8)
    cases = [
        (ValueError, "shape must be", {"resolution": (8,)}),
        (ValueError, "shape must be", {"resolution": (0, 8)}),
        (ValueError, "shape must be", {"resolution": (True, 8)}),
        (ValueError, "at most", {"resolution": (8, 10**6)}),
        (ValueError, r"faces must have shape \[F, 3\]", {"faces": np.array([[0, 1]])}),
        (ValueError, "faces must not be empty", {"faces": np.zeros((0, 3), int)}),
        (TypeError, "faces must hold integers", {"faces": np.array([[0.0, 1.0, 2.0]])}),
        (
            ValueError,
            r"faces must index vertices, in \[0, 2147483647\]",
            {"faces": np.array([[0, 1, -1]])},
        ),
        (ValueError, "only 3 rows", {"faces": np.array([[0, 1, 3]])}),
        (ValueError, r"clip_positions must have shape \[V, 4\]", {"clip": clip[:, :3]}),
        (ValueError, "finite", {"clip": np.where(clip == 1, np.inf, clip)}),
        (ValueError, "finite", {"clip": clip.astype(np.float64) * 1e300}),
        (TypeError, "real numbers", {"clip": clip.astype(np.complex64)}),
        (ValueError, r"K in 1\.\.4", {"attrs": np.ones((3, 5))}),
        (ValueError, r"K in 1\.\.4", {"attrs": np.ones(3)}),
        (ValueError, r"attributes must have shape \[V, K\] = \[3, 2\]", {"attrs": attrs[:2]}),
    ]
    for err, match, kw in cases:
        args = {"clip": clip, "faces": faces, "attrs": attrs, "resolution": res, **kw}
        with pytest.raises(err, match=match):
            glr.render_mesh(ctx, args["clip"], args["faces"], args["attrs"], args["resolution"])
    with pytest.raises(ValueError, match="channels"):
        glr.GLMeshRenderer(ctx, faces, res, channels=5)
    with pytest.raises(TypeError, match=r"moderngl\.Context"):
        glr.render_mesh(None, clip, faces, attrs, res)
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_incomplete_framebuffer_raises_with_status(ctx, monkeypatch):
    import gc

    import moderngl

    monkeypatch.setattr(glr, "framebuffer_status", lambda fbo: "GL_FRAMEBUFFER_UNSUPPORTED")
    old_mode = ctx.gc_mode
    ctx.gc_mode = "context_gc"
    try:
        with pytest.raises(GLError, match="incomplete: GL_FRAMEBUFFER_UNSUPPORTED"):
            glr.GLMeshRenderer(ctx, [[0, 1, 2]], (4, 4))
        gc.collect()
        leaked = [o for o in ctx.objects if not isinstance(o, moderngl.InvalidObject)]
        assert not leaked, f"{len(leaked)} GL objects were not released: {leaked}"
    finally:
        ctx.objects.clear()
        ctx.gc_mode = old_mode
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_gl_state_is_left_as_found(ctx):
    import moderngl

    clip, faces, attrs = overlap_scene((40, 40))
    ref = glr.render_mesh(ctx, clip, faces, attrs, (40, 40))
    # A caller's framebuffer, flags and settings neither change the result nor are changed.
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    ctx.enable(moderngl.BLEND | moderngl.CULL_FACE)
    ctx.front_face, ctx.cull_face, ctx.depth_func = "cw", "front", ">"
    ctx.wireframe = True
    ctx.polygon_offset = (1.0, 8.0)
    _gl._set_enabled(_gl.GL_DEPTH_CLAMP, True)
    depth_range = _gl._gl("glDepthRange", None, ctypes.c_double, ctypes.c_double)
    depth_range(0.25, 0.75)
    before = _gl._fixed_state()
    try:
        got = glr.render_mesh(ctx, clip, faces, attrs, (40, 40))
        for a, b in zip(ref, got, strict=True):
            np.testing.assert_array_equal(a, b)
        assert ctx.fbo is fbo
        assert _gl._fixed_state() == before
        assert _gl._is_enabled(0x0BE2) and _gl._is_enabled(0x0B44)  # GL_BLEND, GL_CULL_FACE
        assert not _gl._is_enabled(0x0B71)  # GL_DEPTH_TEST, as the caller had it
    finally:
        ctx.enable_only(moderngl.NOTHING)
        ctx.front_face, ctx.cull_face, ctx.depth_func = "ccw", "back", "<"
        ctx.wireframe = False
        ctx.polygon_offset = (0.0, 0.0)
        _gl._set_enabled(_gl.GL_DEPTH_CLAMP, False)
        depth_range(0.0, 1.0)
        fbo.release()
    # A released framebuffer left bound breaks nothing; a pending error is reported.
    for a, b in zip(ref, glr.render_mesh(ctx, clip, faces, attrs, (40, 40)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert ctx.error == "GL_NO_ERROR"
    ctx.detect_framebuffer(0).use()
    prog = ctx.program(vertex_shader="#version 330 core\nvoid main() { gl_Position = vec4(0); }")
    vao = ctx.vertex_array(prog, [])
    vao.render(moderngl.POINTS, vertices=1)  # no framebuffer: GL_INVALID_FRAMEBUFFER_OPERATION
    vao.release()
    prog.release()
    with pytest.raises(GLError, match="pending"):
        glr.render_mesh(ctx, clip, faces, attrs, (40, 40))
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_objects_are_released(ctx):
    import gc

    import moderngl

    clip, faces, attrs = overlap_scene((16, 16))
    old_mode = ctx.gc_mode
    ctx.gc_mode = "context_gc"
    try:
        glr.render_mesh(ctx, clip, faces, attrs, (16, 16))
        with glr.GLMeshRenderer(ctx, faces, (16, 16), channels=4) as r:
            r.render(clip, attrs)
            r.render(np.concatenate([clip, clip[:1]]), np.concatenate([attrs, attrs[:1]]))
        with pytest.raises(ValueError):  # fails after allocating
            with glr.GLMeshRenderer(ctx, faces, (16, 16), channels=4) as r:
                r.upload(clip, attrs[:, :2])
        gc.collect()
        leaked = [o for o in ctx.objects if not isinstance(o, moderngl.InvalidObject)]
        assert not leaked, f"{len(leaked)} GL objects were not released: {leaked}"
    finally:
        live = [o for o in ctx.objects if not isinstance(o, moderngl.InvalidObject)]
        ctx.objects.clear()
        for obj in live:
            obj.release()
        ctx.gc_mode = old_mode
    assert ctx.error == "GL_NO_ERROR"
