"""Clip-space semantics of fresnelfit.raster (issue 10): corners at ``w <= 0``, on ``w = 0``,
triangles outside the view volume or straddling ``w = 0``.

What GL draws of a triangle is its points (clip-space convex combinations of the corners) in
the view volume ``-w <= x, y, z <= w``; none with ``w <= 0``.  Two independent references:

* a float64 NumPy solve per pixel centre (``homogeneous_reference``): the point of the
  triangle that projects onto the centre, from ``sum b_i (x_i - X w_i) = 0``,
  ``sum b_i (y_i - Y w_i) = 0``, ``sum b_i = 1``; drawn where ``b >= 0``, ``w > 0`` and
  ``|z| <= w`` (``x`` and ``y`` lie in the viewport by construction).  Its ``b`` are the
  perspective-correct barycentrics and ``(z / w + 1) / 2`` the depth;
* OpenGL itself (``fresnelfit.gl.raster`` on the ``ctx`` fixture), which clips in hardware
  (llvmpipe: against every plane of the view volume).

Pixels whose centre lies within 0.01 px of a boundary (the reference changes its answer when
the centre moves by 0.01 px; vertices snap to 1/256 px) are the fill rule's to decide and are
left out of the comparisons.  Every case is one triangle at 16 x 16 pixels, so one compiled
rasterizer serves them all.
"""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import raster

rz = importlib.import_module("fresnelfit.raster.rasterize")

RES = (16, 16)
FACE = np.array([[0, 1, 2]], np.int32)

CASES = {
    # name: clip positions [3, 4]
    "inside": [[-0.6, -0.5, 0.1, 1.0], [0.7, -0.4, -0.2, 1.0], [0.1, 0.8, 0.3, 1.0]],
    "w=0 corner (z = 0)": [[0.5, 0.5, 0, 0], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "w=0 corner near the view axis": [[0.05, 0.02, 0, 0], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "w=0 corner beyond far": [[0.5, 0.5, 0.3, 0], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "w=0 corner before near": [[0.5, 0.5, -0.3, 0], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "all corners w=0": [[0.5, 0.5, 0, 0], [-0.5, -0.5, 0, 0], [0.5, -0.5, 0, 0]],
    "all corners w<0": [[0.5, 0.5, 0.9, -1], [-0.5, -0.5, 0.9, -1], [0.5, -0.5, 0.9, -1]],
    "one corner w<0": [[0.2, 0.3, 0.5, -1], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "one corner w<0 far beyond far": [[0.2, 0.3, 2.0, -1], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "straddles w=0 (z = 0)": [[0.2, 0.3, 0, -0.5], [-0.5, -0.5, 0, 1], [0.5, -0.5, 0, 1]],
    "two corners w<0": [[0.1, 0.6, 0.0, 1.0], [-0.4, -0.2, 0.0, -0.5], [0.6, -0.3, 0.1, -0.25]],
    "outside: x > w": [[2.0, 0.0, 0.0, 1.0], [3.0, 1.0, 0.0, 1.0], [2.5, -1.0, 0.0, 1.0]],
    "outside: beyond far": [[-0.5, -0.5, 1.5, 1.0], [0.5, -0.5, 1.2, 1.0], [0.0, 0.5, 2.0, 1.0]],
    "outside: mirror image behind the eye": [
        [0.6, 0.5, -0.1, -1.0],
        [-0.7, 0.4, 0.2, -1.0],
        [-0.1, -0.8, -0.3, -1.0],
    ],
    "crosses the near plane": [[-0.5, -0.5, -1.5, 1.0], [0.6, -0.4, 0.5, 1.0], [0.0, 0.7, 0.2, 1]],
}
EMPTY = {
    "all corners w=0",
    "all corners w<0",
    "outside: x > w",
    "outside: beyond far",
    "outside: mirror image behind the eye",
}


def homogeneous_reference(clip, res, clip_distance=None, offset=(0.0, 0.0)):
    """float64: coverage, perspective-correct barycentrics and depth at the pixel centres
    (moved by ``offset`` pixels), by solving for the triangle point that projects there."""
    h, w = res
    v = np.asarray(clip, np.float64)
    i, j = np.mgrid[0:h, 0:w]
    x_ndc = 2 * (j + 0.5 + offset[0]) / w - 1
    y_ndc = 1 - 2 * (i + 0.5 + offset[1]) / h
    a = np.empty((h, w, 3, 3))
    a[..., 0, :] = v[:, 0] - x_ndc[..., None] * v[:, 3]
    a[..., 1, :] = v[:, 1] - y_ndc[..., None] * v[:, 3]
    a[..., 2, :] = 1.0
    ok = np.abs(np.linalg.det(a)) > 1e-300  # else the triangle is seen edge-on there
    a[~ok] = np.eye(3)
    b = np.linalg.solve(a, np.broadcast_to([0.0, 0.0, 1.0], (h, w, 3))[..., None])[..., 0]
    p = b @ v
    vis = ok & np.all(b >= 0, -1) & (p[..., 3] > 0) & (np.abs(p[..., 2]) <= p[..., 3])
    if clip_distance is not None:
        vis &= b @ np.asarray(clip_distance, np.float64) >= 0
    depth = np.where(vis, 0.5 * p[..., 2] / np.where(vis, p[..., 3], 1) + 0.5, 1.0)
    return vis, np.where(vis[..., None], b, 0.0), depth


def unambiguous(clip, res, clip_distance=None, margin=0.01):
    """Pixels whose reference coverage does not change when the centre moves by ``margin``."""
    vis = homogeneous_reference(clip, res, clip_distance)[0]
    sure = np.ones(res, bool)
    for dx, dy in ((margin, 0), (-margin, 0), (0, margin), (0, -margin)):
        sure &= homogeneous_reference(clip, res, clip_distance, (dx, dy))[0] == vis
    return sure


# Barycentrics: measured at most 3.0e-7 from the float64 reference over these cases (the
# homogeneous evaluation about a corner: no division by a small w, whatever the clipping);
# 2e-6 leaves a factor of 6.  Depth, (b . z) / (b . w): measured at most 8.6e-7, in "two
# corners w<0", whose visible points have w down to ~0.05 so that z / w amplifies rounding
# (elsewhere below 1.5e-7); 4e-6 leaves a factor of 4.6.
BARY_TOL = 2e-6
DEPTH_TOL = 4e-6
# GL's own float32 interpolation is further off there: its barycentrics (the one-hot
# attributes) measured 3.2e-6 from the reference in "two corners w<0" (elsewhere below
# 4.2e-7), its depth 4.2e-7; fresnelfit and GL then differ by at most their sum.
GL_BARY_TOL = 1e-5


@pytest.mark.parametrize("name", list(CASES))
def test_clipping_matches_the_float64_reference(name):
    clip = np.float32(CASES[name])
    want, bary, depth = homogeneous_reference(clip, RES)
    sure = unambiguous(clip, RES)
    assert sure.mean() > 0.85, "the case must be decidable at most pixels"
    fr = raster.rasterize(clip, FACE, RES)
    got = np.asarray(fr.mask)
    np.testing.assert_array_equal(got[sure], want[sure])
    if name in EMPTY:
        assert not got.any() and not want.any()
        return
    assert want[sure].sum() >= 8, "the case must draw something"
    both = got & want
    np.testing.assert_allclose(np.asarray(fr.barycentrics)[both], bary[both], atol=BARY_TOL)
    np.testing.assert_allclose(np.asarray(fr.depth)[both], depth[both], atol=DEPTH_TOL)
    # Before: a corner at w = 0 was projected as if w were 1 (visible pixels at depth 0.5) and
    # triangles through w = 0 were drawn as their projections' wrong side.
    assert np.all((np.asarray(fr.depth)[got] >= 0) & (np.asarray(fr.depth)[got] <= 1))


@pytest.mark.gl
@pytest.mark.parametrize("name", list(CASES))
def test_clipping_matches_gl(ctx, name):
    from fresnelfit.gl import raster as glr

    clip = np.float32(CASES[name])
    sure = unambiguous(clip, RES)
    want = homogeneous_reference(clip, RES)[0]
    g = glr.render_mesh(ctx, clip, FACE, np.eye(3, dtype=np.float32), RES)
    fr = raster.rasterize(clip, FACE, RES)
    got = np.asarray(fr.mask)
    # GL against the reference (it is the reference's semantics), then fresnelfit against GL.
    np.testing.assert_array_equal(g[0][sure], want[sure])
    np.testing.assert_array_equal(got[sure], g[0][sure])
    both = got & g[0]
    # GL interpolates the one-hot attributes: its barycentrics (see GL_BARY_TOL).
    np.testing.assert_allclose(np.asarray(fr.barycentrics)[both], g[1][both], atol=GL_BARY_TOL)
    np.testing.assert_allclose(np.asarray(fr.depth)[both], g[2][both], atol=DEPTH_TOL)


def test_projective_rescaling_of_corners_keeps_coverage():
    # A corner c and s c (s > 0) are the same point of the projective plane, so coverage is
    # unchanged; the barycentrics become b_i / s_i renormalized (w is a weight).  -c is the
    # antipodal point: a triangle in front of the eye negated lies behind it (nothing drawn),
    # one straddling w = 0 negated is the complementary triangle (drawn where the reference
    # says).
    rng = np.random.default_rng(5)
    for name in ("inside", "straddles w=0 (z = 0)", "two corners w<0", "crosses the near plane"):
        clip = np.float64(CASES[name])
        base = raster.rasterize(clip.astype(np.float32), FACE, RES)
        m0, b0 = np.asarray(base.mask), np.asarray(base.barycentrics, np.float64)
        sure = unambiguous(clip, RES)
        s = rng.uniform(0.3, 3.0, 3)
        scaled = raster.rasterize((clip * s[:, None]).astype(np.float32), FACE, RES)
        m1 = np.asarray(scaled.mask)
        np.testing.assert_array_equal(m1[sure], m0[sure])
        both = m0 & m1
        expect = b0[both] / s
        expect /= expect.sum(-1, keepdims=True)
        # b0 is within 3e-7 of exact (measured, see BARY_TOL); dividing by s in [0.3, 3] and
        # renormalizing amplifies that by at most 10, plus the rescaled result's own 3e-7:
        # 1e-5 leaves a factor of 3.  The depth of a projective point does not change.
        np.testing.assert_allclose(np.asarray(scaled.barycentrics)[both], expect, atol=1e-5)
        np.testing.assert_allclose(np.asarray(scaled.depth)[both], np.asarray(base.depth)[both],
                                   atol=2 * DEPTH_TOL)  # fmt: skip
        neg = np.asarray(raster.rasterize(-clip.astype(np.float32), FACE, RES).mask)
        if np.all(clip[:, 3] > 0):
            assert not neg.any()
        else:
            sure_neg = unambiguous(-clip, RES)
            want = homogeneous_reference(-clip, RES)[0]
            assert want[sure_neg].any()
            np.testing.assert_array_equal(neg[sure_neg], want[sure_neg])


def test_a_quad_straddling_w_0_is_watertight():
    # Two triangles sharing an edge that crosses w = 0 (both cut by several planes): each
    # pixel of the visible part is drawn by exactly one of them, as the reference says.
    v = np.float32([[-0.6, -0.5, 0.0, 1.0], [0.7, -0.6, 0.0, 1.0], [0.4, 0.3, 0.0, -0.4],
                    [-0.3, 0.5, 0.0, -0.6]])  # fmt: skip
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    counts = sum(np.asarray(raster.rasterize(v, f[None], RES).mask).astype(int) for f in faces)
    assert counts.max() == 1
    full = np.asarray(raster.rasterize(v, faces, RES).mask)
    np.testing.assert_array_equal(full, counts == 1)
    want = np.zeros(RES, bool)
    sure = np.ones(RES, bool)
    for f in faces:
        want |= homogeneous_reference(v[f], RES)[0]
        sure &= unambiguous(v[f], RES)
    assert want[sure].sum() > 30
    np.testing.assert_array_equal(full[sure], want[sure])


def test_jit_gives_the_eager_result_for_clipped_triangles():
    # Under jit the list of triangles cut by several planes has a default capacity (min(F,
    # 1024)) instead of the exact count; the result is the same.
    clips = np.stack([np.float32(CASES[n]) for n in ("two corners w<0", "one corner w<0")])

    @jax.jit
    def draw(c):
        fr = raster.rasterize(c, FACE, RES)
        return fr.triangle_id, fr.barycentrics

    for c in clips:
        eager = raster.rasterize(c, FACE, RES)
        ids, bary = draw(jnp.asarray(c))
        np.testing.assert_array_equal(np.asarray(ids), np.asarray(eager.triangle_id))
        np.testing.assert_allclose(np.asarray(bary), np.asarray(eager.barycentrics), atol=1e-6)


def test_max_clipped_triangles_overflow_is_an_error():
    clip = np.float32(CASES["two corners w<0"])
    with pytest.raises(Exception, match="max_clipped_triangles"):
        jax.block_until_ready(raster.rasterize(clip, FACE, RES, max_clipped_triangles=0).depth)
    # Cut by the near plane only: no entry needed.
    near = np.float32(CASES["crosses the near plane"])
    assert np.asarray(raster.rasterize(near, FACE, RES, max_clipped_triangles=0).mask).any()


def test_clip_distance_is_one_more_plane():
    # gl_ClipDistance semantics: interpolated linearly in clip space, kept where >= 0, on top
    # of the view volume (before, it replaced the near plane).
    clip = np.float32(CASES["crosses the near plane"])
    dist = np.float32([0.8, -0.6, 0.3])
    fr = raster.rasterize(clip, FACE, RES, clip_distance=dist)
    want, bary, _ = homogeneous_reference(clip, RES, dist)
    sure = unambiguous(clip, RES, dist)
    got = np.asarray(fr.mask)
    assert want[sure].sum() >= 8 and (~want & homogeneous_reference(clip, RES)[0]).any()
    np.testing.assert_array_equal(got[sure], want[sure])
    np.testing.assert_allclose(np.asarray(fr.barycentrics)[got & want], bary[got & want],
                               atol=BARY_TOL)  # fmt: skip


@pytest.mark.x64  # float64 positions and central differences
def test_gradients_through_a_triangle_cut_by_several_planes():
    # The visible part of this triangle (corner 2 behind the eye) covers the whole 12 x 16
    # image, so coverage cannot change under small moves and the loss is smooth.
    res = (12, 16)
    v0 = np.array(
        [[-2.15, -2.85, 0.3, 1.48], [3.74, -2.05, 0.11, 0.89], [-1.46, 3.89, 0.02, -1.07]]
    )
    assert homogeneous_reference(v0, res)[0].all()
    tri = rz._classify(jnp.asarray(v0), jnp.asarray(FACE), res, None)
    assert bool(tri[4][0])  # cut by several planes: the polygon clipper's path
    attr0 = np.array([[1.0, 0.0], [0.0, 2.0], [0.5, -1.0]])
    weights = np.random.default_rng(0).normal(size=(*res, 2))

    def loss(v, attr):
        fr = raster.rasterize(v, FACE, res)
        return jnp.sum(raster.interpolate(attr, fr, FACE) * weights) + jnp.sum(fr.depth)

    gv, ga = jax.grad(loss, argnums=(0, 1))(jnp.asarray(v0), jnp.asarray(attr0))
    eps = 1e-6
    for k in np.ndindex(v0.shape):
        d = np.zeros_like(v0)
        d[k] = eps
        fd = (float(loss(v0 + d, attr0)) - float(loss(v0 - d, attr0))) / (2 * eps)
        # Central differences of a smooth float64 loss: truncation ~eps^2, rounding ~1e-10.
        assert float(gv[k]) == pytest.approx(fd, rel=1e-5, abs=1e-8), k
    for k in np.ndindex(attr0.shape):
        d = np.zeros_like(attr0)
        d[k] = eps
        fd = (float(loss(v0, attr0 + d)) - float(loss(v0, attr0 - d))) / (2 * eps)
        assert float(ga[k]) == pytest.approx(fd, rel=1e-6, abs=1e-8), k
