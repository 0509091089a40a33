"""fresnelfit.raster: coverage, fill rule, perspective-correct interpolation, depth, gradients.

References are independent: pixel rectangles and lattice counts by hand, ray-plane
intersections in float64 NumPy, per-triangle coverage counts, float64 finite differences.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fresnelfit import raster


def gl_perspective(fov_y, aspect, near, far):
    """gluPerspective, written out."""
    f = 1 / np.tan(fov_y / 2)
    return np.array(
        [
            [f / aspect, 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )


def to_clip(points, proj):
    p = np.concatenate([points, np.ones((len(points), 1))], 1)
    return (p @ proj.T).astype(np.float32)


def ndc_quad(x0, x1, y0, y1, z=0.0):
    v = np.array([[x0, y0, z, 1], [x1, y0, z, 1], [x1, y1, z, 1], [x0, y1, z, 1]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int32)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(0, 30), st.integers(1, 32), st.integers(0, 20), st.integers(1, 24), st.booleans()
)
def test_axis_aligned_quad_covers_its_pixel_rectangle(j0, nw, i0, nh, flip):
    # Image 32 x 48 (H x W); the quad's edges lie on pixel boundaries, so exactly the pixels
    # [i0, i0 + nh) x [j0, j0 + nw) (clipped to the image) are covered, each by one triangle.
    h, w = 32, 48
    x0, x1 = 2 * j0 / w - 1, 2 * (j0 + nw) / w - 1
    y1, y0 = 1 - 2 * i0 / h, 1 - 2 * (i0 + nh) / h  # row i0 is the top edge
    v, f = ndc_quad(x0, x1, y0, y1)
    if flip:
        f = f[:, ::-1].copy()  # clockwise: still drawn without culling
    fr = raster.rasterize(v, f, (h, w))
    want = np.zeros((h, w), bool)
    want[i0 : i0 + nh, j0 : j0 + nw] = True
    np.testing.assert_array_equal(np.asarray(fr.mask), want)


def coverage_counts(v, faces, res):
    """How many triangles cover each pixel, rasterizing them one at a time."""
    counts = np.zeros(res, int)
    for tri in faces:
        counts += np.asarray(raster.rasterize(v, tri[None], res, max_tile_pairs=4096).mask)
    return counts


def lattice_plane(n, seed, res):
    """An n x n grid of quads filling NDC [-0.8, 0.8]^2 under a random projective warp, with
    vertices snapped to pixel centres so that many edges pass exactly through pixel centres."""
    rng = np.random.default_rng(seed)
    h, w = res
    g = np.linspace(-0.8, 0.8, n + 1)
    xx, yy = np.meshgrid(g, g)
    pts = np.stack([xx.ravel(), yy.ravel()], 1)
    pts[:, 0] += rng.uniform(-0.3, 0.3, len(pts)) / n
    pts[:, 1] += rng.uniform(-0.3, 0.3, len(pts)) / n
    # Snap to pixel centres (x = (j + 1/2) 2/W - 1).
    pts[:, 0] = (np.round((pts[:, 0] + 1) * w / 2 - 0.5) + 0.5) * 2 / w - 1
    pts[:, 1] = 1 - (np.round((1 - pts[:, 1]) * h / 2 - 0.5) + 0.5) * 2 / h
    wgt = rng.uniform(0.5, 2.0, len(pts))  # same NDC point, different w: a projective input
    v = np.stack([pts[:, 0] * wgt, pts[:, 1] * wgt, 0.1 * wgt, wgt], 1).astype(np.float32)
    faces = []
    for r in range(n):
        for c in range(n):
            a, b, d, e = (
                r * (n + 1) + c,
                r * (n + 1) + c + 1,
                (r + 1) * (n + 1) + c,
                (r + 1) * (n + 1) + c + 1,
            )
            if rng.random() < 0.5:
                faces += [[a, b, e], [a, e, d]]
            else:
                faces += [[a, b, d], [b, e, d]]
    faces = np.array(faces, np.int32)
    flip = rng.random(len(faces)) < 0.3  # mixed winding
    faces[flip] = faces[flip][:, ::-1]
    return v, faces


def outline_contains(v, n, res):
    """Pixel centres strictly inside the lattice plane's outline polygon (float64 even-odd
    test), and those within 0.01 px of the outline (ambiguous: the fill rule decides, on
    vertices snapped to 1/256 px, which moves them by up to 0.003 px)."""
    h, w = res
    idx = [c for c in range(n + 1)]  # bottom row, then right column, top row, left column
    idx += [r * (n + 1) + n for r in range(1, n + 1)]
    idx += [n * (n + 1) + c for c in range(n - 1, -1, -1)]
    idx += [r * (n + 1) for r in range(n - 1, 0, -1)]
    vv = v.astype(np.float64)
    px = (vv[idx, 0] / vv[idx, 3] + 1) * w / 2
    py = (1 - vv[idx, 1] / vv[idx, 3]) * h / 2
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    inside = np.zeros(res, bool)
    near = np.zeros(res, bool)
    for k in range(len(idx)):
        x0, y0, x1, y1 = px[k], py[k], px[(k + 1) % len(idx)], py[(k + 1) % len(idx)]
        crosses = (y0 > i) != (y1 > i)
        xc = x0 + (i - y0) * (x1 - x0) / np.where(y1 != y0, y1 - y0, 1)
        inside ^= crosses & (j < xc)
        # distance to the segment
        seg2 = (x1 - x0) ** 2 + (y1 - y0) ** 2
        t = np.clip(((j - x0) * (x1 - x0) + (i - y0) * (y1 - y0)) / seg2, 0, 1)
        near |= np.hypot(j - x0 - t * (x1 - x0), i - y0 - t * (y1 - y0)) < 0.01
    return inside, near


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tessellated_plane_has_no_cracks_and_no_double_coverage(seed):
    # Vertices snapped to pixel centres: many samples lie exactly on shared edges and on
    # shared vertices, the hardest case for a fill rule.
    res = (40, 40)
    v, faces = lattice_plane(5, seed, res)
    counts = coverage_counts(v, faces, res)
    full = np.asarray(raster.rasterize(v, faces, res).mask)
    assert counts.max() == 1  # no pixel drawn twice
    np.testing.assert_array_equal(counts == 1, full)
    # No cracks: exactly the pixel centres inside the outline are covered (samples on the
    # outline itself are the fill rule's to decide).
    inside, near = outline_contains(v, 5, res)
    assert inside.sum() > 400
    np.testing.assert_array_equal(full[~near], inside[~near])


def test_depth_order_does_not_depend_on_submission_order():
    # Two overlapping triangles at different depths (and a third behind both).
    v = np.array(
        [
            [-0.9, -0.9, 0.2, 1],
            [0.7, -0.8, 0.2, 1],
            [0.0, 0.9, 0.2, 1],
            [-0.7, 0.8, -0.3, 1],
            [0.9, 0.7, -0.3, 1],
            [0.1, -0.9, -0.3, 1],
            [-1, -1, 0.8, 1],
            [1, -1, 0.8, 1],
            [0, 1, 0.8, 1],
        ],
        np.float32,
    )
    faces = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]], np.int32)
    a = raster.rasterize(v, faces, (32, 32))
    perm = np.array([2, 0, 1])
    b = raster.rasterize(v, faces[perm], (32, 32))
    ids_b = np.where(np.asarray(b.triangle_id) >= 0, perm[np.asarray(b.triangle_id)], -1)
    np.testing.assert_array_equal(np.asarray(a.triangle_id), ids_b)
    np.testing.assert_array_equal(np.asarray(a.depth), np.asarray(b.depth))
    # The nearest one (z = -0.3) wins where they overlap; depth = (z + 1) / 2.
    assert np.isclose(np.asarray(a.depth)[a.triangle_id == 1], 0.35).all()


def slanted_plane_scene(res):
    """A plane through (0, 0, -3) with normal (0.3, 0.5, 1) seen by a perspective camera at
    the origin looking down -Z; returns clip positions, faces, world positions, projection."""
    proj = gl_perspective(np.radians(60), res[1] / res[0], 0.5, 20.0)
    n = np.array([0.3, 0.5, 1.0])
    n /= np.linalg.norm(n)
    u = np.cross(n, [0, 1, 0])
    u /= np.linalg.norm(u)
    vv = np.cross(n, u)
    g = np.linspace(-2.5, 2.5, 5)
    pts = np.array([[0, 0, -3] + a * u + b * vv for b in g for a in g])
    faces = []
    for r in range(4):
        for c in range(4):
            i = r * 5 + c
            faces += [[i, i + 1, i + 6], [i, i + 6, i + 5]]
    return to_clip(pts, proj), np.array(faces, np.int32), pts, proj, n


def pixel_rays(res, proj):
    """World rays through pixel centres (row 0 at the top) of a camera at the origin."""
    h, w = res
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    ndc = np.stack([2 * j / w - 1, 1 - 2 * i / h, np.ones_like(j), np.ones_like(j)], -1)
    p = ndc @ np.linalg.inv(proj).T
    d = p[..., :3] / p[..., 3:]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def test_interpolation_is_perspective_correct():
    res = (48, 64)
    clip, faces, world, proj, n = slanted_plane_scene(res)
    fr = raster.rasterize(clip, faces, res)
    got = np.asarray(raster.interpolate(world.astype(np.float32), fr, faces))
    rays = pixel_rays(res, proj)
    t = (n @ np.array([0, 0, -3.0])) / (rays @ n)
    want = rays * t[..., None]
    m = np.asarray(fr.mask)
    assert m.sum() > 0.5 * m.size
    # float32 clip coordinates and barycentrics: ~1e-6 relative of a ~3 unit distance.
    np.testing.assert_allclose(got[m], want[m], atol=2e-5)
    # Depth is the window depth of the same points.
    clip_want = np.concatenate([want, np.ones((*res, 1))], -1) @ proj.T
    np.testing.assert_allclose(
        np.asarray(fr.depth)[m], (clip_want[..., 2] / clip_want[..., 3] + 1)[m] / 2, atol=1e-6
    )
    # The barycentrics themselves, against an independent float64 reference: those of the
    # ray-plane hit point in the world-space triangle that covers the pixel.
    ids = np.asarray(fr.triangle_id)[m]
    ref = world_barycentrics(world[faces[ids]], want[m])
    got_b = np.asarray(fr.barycentrics)[m]
    # Measured 3.1e-7: float32 clip coordinates (relative rounding 6e-8) through the 2 x 2
    # homogeneous solve of well-shaped triangles; 2e-6 leaves a factor of 6.
    np.testing.assert_allclose(got_b, ref, rtol=0, atol=2e-6)
    # The test can fail: screen-space (affine) barycentrics, computed here in float64 from the
    # projected corners, miss the reference by up to ~0.1 on this slanted plane (median over
    # pixels ~0.04), four orders of magnitude beyond the tolerance.
    affine = screen_barycentrics(clip.astype(np.float64)[faces[ids]], np.nonzero(m), res)
    assert np.abs(affine - ref).max() > 5e3 * 2e-6
    assert np.median(np.abs(affine - ref).max(-1)) > 1e3 * 2e-6


def world_barycentrics(tri, p):
    """Barycentrics (float64) of points ``p [N, 3]`` on the planes of triangles ``[N, 3, 3]``:
    ``p = b0 v0 + b1 v1 + b2 v2`` solved through the 2 x 2 Gram system of the edges."""
    e1, e2, d = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], p - tri[:, 0]
    g11, g12, g22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)
    det = g11 * g22 - g12**2
    b1, b2 = (r1 * g22 - r2 * g12) / det, (r2 * g11 - r1 * g12) / det
    return np.stack([1 - b1 - b2, b1, b2], -1)


def screen_barycentrics(clip, pixels, res):
    """Affine (screen-space, not perspective-correct) barycentrics of pixel centres ``(i, j)``
    in the projections of clip-space triangles ``[N, 3, 4]`` (float64)."""
    h, w = res
    sx = (clip[..., 0] / clip[..., 3] + 1) * w / 2
    sy = (1 - clip[..., 1] / clip[..., 3]) * h / 2
    py, px = pixels[0] + 0.5, pixels[1] + 0.5

    def cross(ax, ay, bx, by, cx, cy):
        return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)

    area = cross(sx[:, 0], sy[:, 0], sx[:, 1], sy[:, 1], sx[:, 2], sy[:, 2])
    l0 = cross(px, py, sx[:, 1], sy[:, 1], sx[:, 2], sy[:, 2]) / area
    l1 = cross(sx[:, 0], sy[:, 0], px, py, sx[:, 2], sy[:, 2]) / area
    return np.stack([l0, l1, 1 - l0 - l1], -1)


def test_near_plane_clipping_matches_ray_casting():
    # A ground plane y = -1 from z = +5 (behind the camera) to z = -15: it crosses the near
    # plane; the visible part must still match ray-plane intersection.
    res = (32, 48)
    proj = gl_perspective(np.radians(70), res[1] / res[0], 0.3, 30.0)
    pts = np.array([[-8, -1, 5], [8, -1, 5], [8, -1, -15], [-8, -1, -15]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    fr = raster.rasterize(to_clip(pts, proj), faces, res)
    got = np.asarray(raster.interpolate(pts.astype(np.float32), fr, faces))
    rays = pixel_rays(res, proj)
    t = -1 / rays[..., 1]
    hit = (t > 0) & (np.abs(rays[..., 0] * t) < 8) & (rays[..., 2] * t > -15)
    m = np.asarray(fr.mask)
    # Coverage: the lower half of the image, except the horizon's neighbourhood where the
    # plane ends at z = -15 (both decide the same pixels there: compare away from it).
    far_edge = np.abs(rays[..., 2] * np.where(t > 0, t, 0) + 15) < 1.0
    np.testing.assert_array_equal(m[~far_edge], hit[~far_edge])
    np.testing.assert_allclose(got[m & ~far_edge], (rays * t[..., None])[m & ~far_edge], atol=1e-3)


def test_backface_culling():
    v, f = ndc_quad(-0.5, 0.5, -0.5, 0.5)
    front = raster.rasterize(v, f, (16, 16), cull_backfaces=True)
    assert np.asarray(front.mask).sum() == 64  # CCW in NDC: front-facing, kept
    back = raster.rasterize(v, f[:, ::-1].copy(), (16, 16), cull_backfaces=True)
    assert np.asarray(back.mask).sum() == 0


@pytest.mark.x64  # float64 positions and central differences: JAX must compute in float64
def test_gradients_match_float64_finite_differences():
    # One big triangle covering the whole image: coverage cannot change under small moves, so
    # the loss is smooth in the positions and attributes.
    res = (12, 16)
    v0 = np.array([[-3.0, -3.0, 0.1, 1.0], [4.0, -2.5, 0.3, 1.5], [0.2, 4.0, -0.2, 0.8]])
    faces = np.array([[0, 1, 2]], np.int32)
    attr0 = np.array([[1.0, 0.0], [0.0, 2.0], [0.5, -1.0]])
    weights = np.random.default_rng(0).normal(size=(*res, 2))

    def loss(v, attr):
        fr = raster.rasterize(v, faces, res)
        return jnp.sum(raster.interpolate(attr, fr, faces) * weights)

    gv, ga = jax.grad(loss, argnums=(0, 1))(jnp.asarray(v0), jnp.asarray(attr0))
    eps = 1e-6
    for k in np.ndindex(v0.shape):
        d = np.zeros_like(v0)
        d[k] = eps
        fd = (float(loss(v0 + d, attr0)) - float(loss(v0 - d, attr0))) / (2 * eps)
        assert float(gv[k]) == pytest.approx(fd, rel=1e-5, abs=1e-8), k
    for k in np.ndindex(attr0.shape):
        d = np.zeros_like(attr0)
        d[k] = eps
        fd = (float(loss(v0, attr0 + d)) - float(loss(v0, attr0 - d))) / (2 * eps)
        assert float(ga[k]) == pytest.approx(fd, rel=1e-6, abs=1e-8), k


def test_gradients_are_finite_with_background_and_degenerate_triangles():
    v = jnp.asarray(
        [[-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1], [0.0, 0.5, 0, 1], [0.2, 0.2, 0, 1]], jnp.float32
    )
    faces = np.array([[0, 1, 2], [3, 3, 3], [0, 1, 1]], np.int32)  # two degenerate faces

    def loss(v):
        fr = raster.rasterize(v, faces, (16, 16))
        return jnp.sum(raster.interpolate(v[:, :3], fr, faces) ** 2) + jnp.sum(fr.depth)

    g = jax.grad(loss)(v)
    assert np.all(np.isfinite(np.asarray(g)))


def test_jit_and_vmap_over_cameras():
    v, f = ndc_quad(-0.5, 0.5, -0.5, 0.5)
    shifts = jnp.asarray([[0.0, 0.0], [0.25, 0.0], [0.0, -0.25]], jnp.float32)

    def render(shift):
        moved = jnp.asarray(v).at[:, :2].add(shift)
        fr = raster.rasterize(moved, f, (16, 16), max_tile_pairs=64)
        return fr.mask.sum()

    counts = jax.jit(jax.vmap(render))(shifts)
    np.testing.assert_array_equal(np.asarray(counts), [64, 64, 64])


@pytest.mark.parametrize(
    "args, kwargs, exc, match",
    [
        ((np.zeros((3, 3)), [[0, 1, 2]], (8, 8)), {}, ValueError, r"clip_positions must have"),
        ((np.zeros((3, 4)), [[0, 1, 3]], (8, 8)), {}, ValueError, r"faces must index"),
        ((np.zeros((3, 4)), [[0, 1, -1]], (8, 8)), {}, ValueError, r"faces must index"),
        ((np.zeros((3, 4)), [[0, 1, 2, 0]], (8, 8)), {}, ValueError, r"\[F, 3\]"),
        ((np.zeros((3, 4)), [[0.0, 1, 2]], (8, 8)), {}, TypeError, r"integers"),
        ((np.full((3, 4), np.nan), [[0, 1, 2]], (8, 8)), {}, ValueError, r"finite"),
        ((np.zeros((3, 4)), [[0, 1, 2]], (8, 0)), {}, ValueError, r"shape"),
        ((np.zeros((3, 4)), [[0, 1, 2]], (8, 8)), {"max_tile_pairs": 0}, ValueError, "positive"),
    ],
)  # (more cases: tests/test_raster_inputs.py)
def test_invalid_input(args, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        raster.rasterize(*args, **kwargs)


def test_capacity_overflow_is_an_error():
    v, f = ndc_quad(-1, 1, -1, 1)
    with pytest.raises(Exception, match="max_tile_pairs"):
        jax.block_until_ready(raster.rasterize(v, f, (64, 64), max_tile_pairs=8).triangle_id)


@pytest.fixture(scope="module")
def sphere_camera():
    from fresnelfit import camera

    eye, target, up = (0.3, 0.4, 3.0), (0, 0, 0), (0, 1, 0)
    return camera.Camera.look_at(eye, target, up, np.radians(40), 1.0, 0.5, 10)


def ray_sphere(cam, res):
    """Analytic coverage and outward normals of the unit sphere, per pixel (float64)."""
    rays = np.asarray(cam.ray_directions(res), np.float64)
    eye = np.asarray(cam.eye, np.float64)
    b = rays @ eye
    disc = b * b - (eye @ eye - 1)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0))
    return hit, eye + t[..., None] * rays


def test_sphere_coverage_and_normals_converge_to_ray_casting(sphere_camera):
    from fresnelfit import mesh

    res = (64, 64)
    hit, point = ray_sphere(sphere_camera, res)
    errors = []
    for n in (8, 32, 128):
        m = mesh.uv_sphere(n, 2 * n)
        fr = raster.rasterize(sphere_camera.project(m.vertices), m.faces, res)
        normals = np.array(raster.interpolate(m.normals, fr, m.faces), np.float64)
        normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
        covered = np.asarray(fr.mask)
        both = covered & hit
        cos = np.clip(np.sum(normals[both] * point[both], -1), -1, 1)
        errors.append((np.mean(covered != hit), np.degrees(np.arccos(cos)).max()))
    # The polygon is inscribed in the sphere: its silhouette falls short by ~(1 - cos(pi/n)) of
    # the radius (a ring of pixels: 8 -> ~1.5 px, 128 -> ~0.01 px) and interpolated normals
    # miss the true ones by up to ~half a facet angle.  Both must fall with tessellation.
    (m8, a8), (m32, a32), (m128, a128) = errors
    assert m8 > m32 >= m128 and a8 > a32 > a128
    assert m128 <= 2e-3  # only pixels whose centre is within ~0.01 px of the silhouette
    assert a128 <= 1.5 and a8 <= 25
