"""GL cube-map lookups (fresnelfit.gl.envmap) against an independent NumPy reference, and
fresnelfit's JAX ``CubeMap`` against GL.

The reference is written here from the OpenGL specification's cube-map table (README,
"Conventions", "Cube maps"): the face is the axis of the largest |component|,
``(sc, tc, ma)`` per the table, ``s = (sc/|ma| + 1)/2``, ``t = (tc/|ma| + 1)/2``, the nearest
texel is ``(floor(t N), floor(s N))`` clamped to the face, and bilinear filtering mixes the 2x2
texels around ``(s N - 1/2, t N - 1/2)``.  Seams use a second, geometric description of the
faces (each face's axis and the directions of increasing column and row): a texel of the 2x2
footprint that falls off the face is the texel of the adjacent face containing its (virtual)
centre, and at a cube corner, where only three texels exist, the fourth is their average.
Everything is computed in float64 from the float32 directions GL sees.

Exact ties between |components| are implementation-defined in GL.  llvmpipe breaks them with z
over y over x (checked below); on other drivers the tests accept any tied face.

Accuracy criteria:

* nearest filtering: the very texel (exact equality, random-valued faces so a wrong texel
  shows).  A direction whose ``s N`` or ``t N`` lies within ``BOUNDARY_TOL`` texels of a texel
  boundary is rounding-ambiguous (GL rounds ``s`` in float32, a few ulps): there either texel is
  accepted, and such directions must stay rare (< 1 %).
* linear filtering, texel values in [0, 1]: ``|GL - reference| <= linear_atol(N) = 4 N eps32``
  (1.9e-5 at N = 40).  The error comes from rounding ``s`` to float32 (a relative ulp of ``s``
  moves the texel coordinate by ``N`` ulps of 1, times a texel difference of at most 1), so it
  grows with N: on llvmpipe (float weights for float textures) the worst observed against the
  float64 reference is 1.1e-6 at N = 16, 3.3e-6 at N = 40 and 6.8e-6 at N = 128 (JAX against
  GL: 1.6e-6, 5.8e-6, 1.5e-5), which leaves a factor of 4 or more for drivers with coarser
  weights or an approximate reciprocal.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from fresnelfit.gl import GLError, _gl, gl_info, load_shader_source
from fresnelfit.gl import envmap as glenv
from fresnelfit.gl import fresnel as glf

EPS32 = float(np.finfo(np.float32).eps)
BOUNDARY_TOL = 1e-4  # texels


def linear_atol(n: int) -> float:
    return 4 * n * EPS32


# --------------------------------------------------------------------------------------------
# Fixtures


# ``ctx``: the module-scoped headless GL context fixture of tests/conftest.py.


@pytest.fixture(scope="module")
def is_llvmpipe(ctx) -> bool:
    return "llvmpipe" in gl_info(ctx)["renderer"]


def random_faces(rng, n: int, channels: int = 3) -> np.ndarray:
    return rng.random((6, n, n, channels), dtype=np.float32)


def random_directions(rng, count: int) -> np.ndarray:
    return rng.normal(size=(count, 3)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Independent NumPy reference (float64)

# The OpenGL specification's table: face -> ((axis, sign) of sc, (axis, sign) of tc, axis of ma).
GL_TABLE = {
    0: ((2, -1), (1, -1), 0),  # +X: sc = -rz, tc = -ry, ma = rx
    1: ((2, +1), (1, -1), 0),  # -X: sc = +rz, tc = -ry
    2: ((0, +1), (2, +1), 1),  # +Y: sc = +rx, tc = +rz
    3: ((0, +1), (2, -1), 1),  # -Y: sc = +rx, tc = -rz
    4: ((0, +1), (1, -1), 2),  # +Z: sc = +rx, tc = -ry
    5: ((0, -1), (1, -1), 2),  # -Z: sc = -rx, tc = -ry
}

# The same faces described geometrically, as seen from the cube's centre: the face's axis, the
# direction in which its column index grows ("right") and the one in which its row grows
# ("down": row 0 is the top).  +X, -X, +Z, -Z have +Y at the top; +Y has -Z at the top and
# -Y has +Z at the top, both with +X to the right.
GEOMETRY = {
    0: ((1, 0, 0), (0, 0, -1), (0, -1, 0)),
    1: ((-1, 0, 0), (0, 0, 1), (0, -1, 0)),
    2: ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
    3: ((0, -1, 0), (1, 0, 0), (0, 0, -1)),
    4: ((0, 0, 1), (1, 0, 0), (0, -1, 0)),
    5: ((0, 0, -1), (-1, 0, 0), (0, -1, 0)),
}
LLVMPIPE_TIE_ORDER = (2, 1, 0)  # z wins a tie with x or y, y wins a tie with x


def ref_face(d: np.ndarray, order=LLVMPIPE_TIE_ORDER) -> np.ndarray:
    """Face of each direction: argmax |r|, exact ties going to the first axis of ``order``."""
    a = np.abs(d)
    top = a.max(axis=-1)
    axis = np.full(d.shape[:-1], -1)
    for ax in order:
        axis = np.where((axis < 0) & (a[..., ax] == top), ax, axis)
    major = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    return 2 * axis + (major < 0)


def tied_faces(d: np.ndarray) -> list[np.ndarray]:
    """For each axis order's winner: the faces GL may choose (all tied axes), as a list."""
    orders = [(0, 1, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0), (1, 0, 2), (0, 2, 1)]
    return [ref_face(d, order) for order in orders]


def is_tie(d: np.ndarray) -> np.ndarray:
    """Whether the largest |component| is shared by two or three axes (GL may pick either)."""
    faces = tied_faces(d)
    return np.any([f != faces[0] for f in faces], axis=0)


def ref_st(d: np.ndarray, face: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, t) of each direction on the given face, from GL_TABLE."""
    s = np.empty(d.shape[:-1])
    t = np.empty(d.shape[:-1])
    for k, ((sa, ss), (ta, ts), ma) in GL_TABLE.items():
        on = face == k
        m = np.abs(d[on, ma])
        s[on] = (ss * d[on, sa] / m + 1) / 2
        t[on] = (ts * d[on, ta] / m + 1) / 2
    return s, t


def ref_texel(n: int, s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest texel (row, column): (floor(t N), floor(s N)) clamped to [0, N - 1]."""
    row = np.clip(np.floor(t * n), 0, n - 1).astype(int)
    col = np.clip(np.floor(s * n), 0, n - 1).astype(int)
    return row, col


def near_boundary(n: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Whether s N or t N is within BOUNDARY_TOL of an interior texel boundary."""

    def close(x):
        k = np.round(x * n)
        return (np.abs(x * n - k) < BOUNDARY_TOL) & (k > 0) & (k < n)

    return close(s) | close(t)


def ref_nearest(faces: np.ndarray, d: np.ndarray, order=LLVMPIPE_TIE_ORDER):
    """``(values [..., C], ambiguous [...])``: the reference texel and whether rounding can
    move GL to a neighbour."""
    d = np.asarray(d, np.float64)
    face = ref_face(d, order)
    s, t = ref_st(d, face)
    row, col = ref_texel(faces.shape[1], s, t)
    return faces[face, row, col], near_boundary(faces.shape[1], s, t)


def texel_direction(face, row, col, n: int) -> np.ndarray:
    """Direction of the (possibly virtual, off-face) centre of texel (row, col) of ``face``."""
    face, row, col = np.broadcast_arrays(face, row, col)
    out = np.empty((*face.shape, 3))
    for k, (axis, right, down) in GEOMETRY.items():
        on = face == k
        x = 2 * (col[on] + 0.5) / n - 1
        y = 2 * (row[on] + 0.5) / n - 1
        out[on] = np.asarray(axis) + x[:, None] * np.asarray(right) + y[:, None] * np.asarray(down)
    return out


def ref_seamless_bilinear(faces: np.ndarray, d: np.ndarray, order=LLVMPIPE_TIE_ORDER):
    """Seamless bilinear filtering (GL_TEXTURE_CUBE_MAP_SEAMLESS) in float64, ``[..., C]``.

    The 2x2 footprint around (s N - 1/2, t N - 1/2) on the direction's face; a footprint texel
    off the face by one axis is the texel of the adjacent face containing its virtual centre
    (nearest lookup of that direction); one off by both axes (a cube corner) is the average of
    the three others.
    """
    n = faces.shape[1]
    d = np.asarray(d, np.float64)
    face = ref_face(d, order)
    s, t = ref_st(d, face)
    x, y = s * n - 0.5, t * n - 0.5
    j0, i0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - j0)[..., None], (y - i0)[..., None]

    def texel(i, j):
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        ci, cj = np.clip(i, 0, n - 1), np.clip(j, 0, n - 1)
        own = faces[face, ci, cj].astype(np.float64)
        away = texel_direction(face, i, j, n)  # off by one axis: on the adjacent face
        f2 = ref_face(away, order)
        s2, t2 = ref_st(away, f2)
        r2, c2 = ref_texel(n, s2, t2)
        other = faces[f2, r2, c2].astype(np.float64)
        return np.where(inside[..., None], own, other), inside

    corners = {(a, b): texel(i0 + a, j0 + b) for a in (0, 1) for b in (0, 1)}
    vals = {k: v for k, (v, _) in corners.items()}
    for a in (0, 1):
        for b in (0, 1):
            ii, jj = i0 + a, j0 + b
            both_out = ((ii < 0) | (ii >= n)) & ((jj < 0) | (jj >= n))
            if both_out.any():
                avg = (vals[(1 - a, b)] + vals[(a, 1 - b)] + vals[(1 - a, 1 - b)]) / 3
                vals[(a, b)] = np.where(both_out[..., None], avg, vals[(a, b)])
    top = vals[(0, 0)] * (1 - fx) + vals[(0, 1)] * fx
    bottom = vals[(1, 0)] * (1 - fx) + vals[(1, 1)] * fx
    return top * (1 - fy) + bottom * fy


def inside_mask(n: int, d: np.ndarray, margin: float = 1.0) -> np.ndarray:
    """Directions whose texel coordinates are more than ``margin`` texels from the face edges."""
    d = np.asarray(d, np.float64)
    s, t = ref_st(d, ref_face(d))
    return (s * n > margin) & (s * n < n - margin) & (t * n > margin) & (t * n < n - margin)


def edge_and_corner_directions() -> np.ndarray:
    """Directions exactly on the 12 edges and 8 corners (exact ties) and just beside them.

    Per edge ``(+-1, +-1, u)`` (and its permutations), 17 values of ``u``: the two ends (cube
    corners) and 15 points off texel boundaries.  Each is also taken with the second component
    nudged toward the cube's inside by 2^-22 (a few float32 ulps: the face is unambiguous,
    except at the ends where |u| = 1 still ties, and the texel is at the very edge), 2^-12 and
    2^-6 (texels near the seam), or outward by the same amounts (then it is the major axis).
    At each corner, small perturbations of all three components.
    """
    out = []
    along = np.concatenate([[-1.0, 1.0], np.linspace(-0.93, 0.91, 15)])
    for sa in (1, -1):
        for sb in (1, -1):
            for u in along:
                for delta in (
                    0.0,
                    2.0**-22,
                    -(2.0**-22),
                    2.0**-12,
                    -(2.0**-12),
                    2.0**-6,
                    -(2.0**-6),
                ):
                    b = sb * (1 - delta)
                    out += [(sa, b, u), (sa, u, b), (u, sa, b)]
    for corner in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).reshape(3, -1).T:
        out.append(corner)
        for delta in (2.0**-22, 2.0**-12, 2.0**-6):
            for perm in ((0, 1, 2), (1, 2, 0), (2, 0, 1), (0, 2, 1)):
                scale = 1 - delta * np.array([0.0, 1.0, 2.0])[list(perm)]
                out.append(corner * scale)
    return np.array(out, dtype=np.float32)


def axis_directions() -> np.ndarray:
    return np.concatenate([np.eye(3), -np.eye(3)]).astype(np.float32)


def assert_nearest_matches(got, faces, d, is_llvmpipe, what):
    """GL's nearest values against the reference: exact where unambiguous, else a candidate."""
    d64 = np.asarray(d, np.float64)
    primary, ambiguous = ref_nearest(faces, d64)
    # Every value must be one of the candidate texels: any tied face, either side of a boundary.
    cands = []
    for face in tied_faces(d64):
        s, t = ref_st(d64, face)
        for ds in (-BOUNDARY_TOL, 0.0, BOUNDARY_TOL):
            for dt in (-BOUNDARY_TOL, 0.0, BOUNDARY_TOL):
                n = faces.shape[1]
                row, col = ref_texel(n, s + dt / n, t + ds / n)
                cands.append(faces[face, row, col])
    ok = np.any([np.all(got == c, axis=-1) for c in cands], axis=0)
    bad = np.flatnonzero(~ok)
    assert bad.size == 0, (
        f"{what}: {bad.size} of {len(d)} lookups return no candidate texel; first at "
        f"direction {d[bad[0]]}: GL {got[bad[0]]}, reference {primary[bad[0]]}"
    )
    assert ambiguous.mean() < 0.01, f"{what}: {ambiguous.mean():.2%} rounding-ambiguous"
    tie = is_tie(d64)
    strict = ~ambiguous & (~tie | is_llvmpipe)
    wrong = np.flatnonzero(strict & ~np.all(got == primary, axis=-1))
    assert wrong.size == 0, (
        f"{what}: {wrong.size} lookups differ from the reference texel; first at direction "
        f"{d[wrong[0]]} (reference face {ref_face(d64[wrong[0]])}): GL {got[wrong[0]]}, "
        f"reference {primary[wrong[0]]}"
    )


# --------------------------------------------------------------------------------------------
# GL against the reference


@pytest.mark.gl
def test_seamless_filtering_is_on(ctx):
    """GL_TEXTURE_CUBE_MAP_SEAMLESS is enabled (glIsEnabled) and does what it says."""
    import ctypes

    is_enabled = _gl._gl_function("glIsEnabled", ctypes.c_ubyte, ctypes.c_uint)
    assert is_enabled(0x884F) == 1  # GL_TEXTURE_CUBE_MAP_SEAMLESS
    n = 8
    faces = np.broadcast_to(np.arange(6, dtype=np.float32)[:, None, None, None], (6, n, n, 1))
    # Edge midpoints: each mixes its two faces half and half; corners: the three faces' mean.
    edges, expect = [], []
    for a in range(3):
        for b in range(a + 1, 3):
            for sa in (1, -1):
                for sb in (1, -1):
                    d = np.zeros(3)
                    d[a], d[b] = sa, sb
                    edges.append(d)
                    expect.append((2 * a + (sa < 0) + 2 * b + (sb < 0)) / 2)
    corners = np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).reshape(3, -1).T
    for c in corners:
        edges.append(c)
        expect.append(sum(2 * k + (c[k] < 0) for k in range(3)) / 3)
    for method in glenv.METHODS:
        got = glenv.sample_cube(ctx, faces, np.array(edges), method=method)[:, 0]
        np.testing.assert_allclose(got, expect, rtol=0, atol=2e-6, err_msg=method)


@pytest.mark.gl
@pytest.mark.parametrize("method", glenv.METHODS)
def test_nearest_at_random_directions(ctx, rng, is_llvmpipe, method):
    faces = random_faces(rng, 40)
    d = np.concatenate([random_directions(rng, 20_000), axis_directions()])
    got = glenv.sample_cube(ctx, faces, d, filter="nearest", method=method)
    assert got.shape == (len(d), 3) and got.dtype == np.float32
    assert_nearest_matches(got, faces, d, is_llvmpipe, f"random directions ({method})")


@pytest.mark.gl
@pytest.mark.parametrize("method", glenv.METHODS)
def test_nearest_at_edges_and_corners(ctx, rng, is_llvmpipe, method):
    faces = random_faces(rng, 16)
    d = edge_and_corner_directions()
    got = glenv.sample_cube(ctx, faces, d, filter="nearest", method=method)
    assert_nearest_matches(got, faces, d, is_llvmpipe, f"edges and corners ({method})")


@pytest.mark.gl
def test_llvmpipe_breaks_ties_z_then_y(ctx, is_llvmpipe):
    """The tie rule the reference (and cubemap.glsl) assume for llvmpipe, shown directly."""
    if not is_llvmpipe:
        pytest.skip("exact ties are implementation-defined; this records llvmpipe's rule")
    faces = np.broadcast_to(np.arange(6, dtype=np.float32)[:, None, None, None], (6, 4, 4, 1))
    d = [(1, 1, 0.3), (1, 0.3, 1), (0.3, 1, 1), (1, 1, 1), (-1, -1, 0.3), (-1, 0.3, -1)]
    got = glenv.sample_cube(ctx, faces, np.array(d), filter="nearest")[:, 0]
    np.testing.assert_array_equal(got, [2, 4, 4, 4, 3, 5])  # +Y, +Z, +Z, +Z, -Y, -Z


@pytest.mark.gl
@pytest.mark.parametrize("method", glenv.METHODS)
def test_linear_inside_faces_matches_bilinear(ctx, rng, method):
    n = 40
    faces = random_faces(rng, n)
    d = random_directions(rng, 20_000)
    d = d[inside_mask(n, d)]
    assert len(d) > 15_000
    got = glenv.sample_cube(ctx, faces, d, filter="linear", method=method)
    ref = ref_seamless_bilinear(faces, d)  # inside the faces: plain bilinear
    err = np.abs(got - ref).max()
    assert err <= linear_atol(n), f"max |GL - bilinear| = {err:.3g} > {linear_atol(n):.3g}"


@pytest.mark.gl
def test_linear_at_seams_and_corners_matches_seamless_reference(ctx, rng):
    n = 16
    faces = random_faces(rng, n)
    d = np.concatenate([edge_and_corner_directions(), random_directions(rng, 5000)])
    got = glenv.sample_cube(ctx, faces, d, filter="linear")
    ref = ref_seamless_bilinear(faces, d)
    err = np.abs(got - ref).max(axis=-1)
    worst = int(err.argmax())
    assert err[worst] <= linear_atol(n), (
        f"max |GL - seamless bilinear| = {err[worst]:.3g} at direction {d[worst]}: "
        f"GL {got[worst]}, reference {ref[worst]}"
    )


@pytest.mark.gl
def test_face_orientation_with_one_bright_texel_per_face(ctx):
    """One bright texel per face, at an asymmetric place: a flip or transpose would move it."""
    n = 12
    faces = np.zeros((6, n, n, 2), np.float32)
    spots = [(1, n - 3), (2, 4), (n - 2, 1), (3, n - 5), (n - 4, n - 2), (5, 2)]
    for k, (i, j) in enumerate(spots):
        faces[k, i, j] = (1.0, k)
    for k, (i, j) in enumerate(spots):
        hit = texel_direction(k, i, j, n)
        away = texel_direction(k, np.array([i - 1, i + 1, i, i]), np.array([j, j, j - 1, j + 1]), n)
        got = glenv.sample_cube(ctx, faces, np.concatenate([hit[None], away]), filter="nearest")
        np.testing.assert_array_equal(got[0], (1.0, k), err_msg=f"face {k}")
        np.testing.assert_array_equal(got[1:, 0], 0.0, err_msg=f"face {k}, neighbours")
    # In words, for the +X face: row 0 is toward +Y and column 0 toward +Z.
    marker = np.zeros((6, n, n, 1), np.float32)
    marker[0, 0, 0] = 1.0
    got = glenv.sample_cube(
        ctx, marker, np.array([[1.0, 0.99, 0.99], [1.0, -0.99, 0.99]]), filter="nearest"
    )
    np.testing.assert_array_equal(got[:, 0], [1.0, 0.0])


@pytest.mark.gl
def test_every_texel_centre_returns_its_texel(ctx, rng):
    """Sampling at all 6 N^2 texel centres (geometric description) reproduces ``faces``: no flip."""
    n = 24
    faces = random_faces(rng, n, 4)
    k, i, j = np.meshgrid(np.arange(6), np.arange(n), np.arange(n), indexing="ij")
    d = texel_direction(k, i, j, n)
    for method in glenv.METHODS:
        got = glenv.sample_cube(ctx, faces, d, filter="nearest", method=method)
        np.testing.assert_array_equal(got, faces, err_msg=method)
        got = glenv.sample_cube(ctx, faces, d, filter="linear", method=method)
        np.testing.assert_allclose(got, faces, rtol=0, atol=linear_atol(n), err_msg=method)


@pytest.mark.gl
def test_methods_agree(ctx, rng):
    faces = random_faces(rng, 32)
    d = np.concatenate([random_directions(rng, 5000), edge_and_corner_directions()])
    with glenv.GLCubeMap(ctx, faces, mipmaps="gl") as cube:
        for kw in ({"filter": "nearest"}, {"filter": "linear"}, {"lod": 1.3}):
            a = cube.sample(d, method="fragment", **kw)
            b = cube.sample(d, method="transform_feedback", **kw)
            # llvmpipe's fragment and vertex paths round differently by up to ~1 ulp of 1.
            np.testing.assert_allclose(a, b, rtol=0, atol=4 * EPS32, err_msg=str(kw))
            if kw.get("filter") == "nearest":
                np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------------
# Mip levels


def box_chain(faces: np.ndarray) -> list[np.ndarray]:
    """2x2 box averages down to 1x1 (what glGenerateMipmap computes for power-of-two sizes)."""
    levels = [faces.astype(np.float64)]
    while levels[-1].shape[1] > 1:
        f = levels[-1]
        levels.append(
            0.25 * (f[:, ::2, ::2] + f[:, 1::2, ::2] + f[:, ::2, 1::2] + f[:, 1::2, 1::2])
        )
    return levels


@pytest.mark.gl
def test_gl_built_mipmaps_and_trilinear(ctx, rng):
    n = 32
    faces = random_faces(rng, n)
    chain = box_chain(faces)
    with glenv.GLCubeMap(ctx, faces, mipmaps="gl") as cube:
        assert cube.levels == 6
        for level, ref in enumerate(chain):
            m = ref.shape[1]
            k, i, j = np.meshgrid(np.arange(6), np.arange(m), np.arange(m), indexing="ij")
            d = texel_direction(k, i, j, m)
            got = cube.sample(d, filter="nearest", lod=float(level))
            np.testing.assert_allclose(got, ref, rtol=0, atol=4 * EPS32, err_msg=f"level {level}")
        d = random_directions(rng, 4000)
        d = d[inside_mask(n, d, margin=4.0)]
        for lod in (0.25, 1.5, 2.75):
            lo = int(np.floor(lod))
            w = lod - lo
            ref = (1 - w) * ref_seamless_bilinear(chain[lo], d) + w * ref_seamless_bilinear(
                chain[lo + 1], d
            )
            got = cube.sample(d, lod=lod)
            np.testing.assert_allclose(got, ref, rtol=0, atol=linear_atol(n), err_msg=f"lod {lod}")
        # lod per direction, and clamping to the chain
        lods = np.linspace(-1, 9, len(d)).astype(np.float32)
        got = cube.sample(d, lod=lods)
        np.testing.assert_array_equal(got[lods <= 0], cube.sample(d[lods <= 0]))
        top = ref_seamless_bilinear(chain[5], d)  # 1x1 faces: every lookup crosses seams
        np.testing.assert_allclose(got[lods >= 5], top[lods >= 5], rtol=0, atol=linear_atol(n))


@pytest.mark.gl
def test_passed_in_mipmaps(ctx, rng):
    n = 16
    faces = random_faces(rng, n, 2)
    levels = [random_faces(rng, n >> k, 2) for k in (1, 2)]  # a partial chain: MAX_LEVEL = 2
    with glenv.GLCubeMap(ctx, faces, mipmaps=levels) as cube:
        assert cube.levels == 3
        for level, ref in enumerate([faces, *levels]):
            m = ref.shape[1]
            k, i, j = np.meshgrid(np.arange(6), np.arange(m), np.arange(m), indexing="ij")
            d = texel_direction(k, i, j, m)
            np.testing.assert_array_equal(cube.sample(d, filter="nearest", lod=level), ref)
        d = texel_direction(0, 1, 2, 4)[None]  # lod beyond the chain: clamped to level 2
        np.testing.assert_array_equal(
            cube.sample(d, filter="nearest", lod=7.0), levels[1][0, 1:2, 2]
        )


# --------------------------------------------------------------------------------------------
# The GLSL library


def glsl_cube_texcoords(ctx, d: np.ndarray) -> np.ndarray:
    """(s, t, face) by cubemap.glsl's cubemap_st, and cubemap_direction's round trip."""
    body = (
        "in float in_x;\nin float in_y;\nin float in_z;\nout vec4 out_value;\n"
        "void main() {\n"
        "    vec3 r = vec3(in_x, in_y, in_z);\n"
        "    vec3 stf = cubemap_st(r);\n"
        "    vec3 back = cubemap_direction(int(stf.z), stf.xy);\n"
        "    out_value = vec4(stf, float(cubemap_face(back) == int(stf.z)));\n"
        "}\n"
    )
    shader = glf.assemble_shader(body, includes=("cubemap.glsl",))
    return _gl._transform_feedback(ctx, shader, ["x", "y", "z"], d, 4, "cubemap_st")


@pytest.mark.gl
def test_glsl_texcoords_match_reference_and_sampler(ctx, rng, is_llvmpipe):
    d = np.concatenate([random_directions(rng, 5000), edge_and_corner_directions()])
    out = glsl_cube_texcoords(ctx, d)
    face = ref_face(np.asarray(d, np.float64))
    s, t = ref_st(np.asarray(d, np.float64), face)
    np.testing.assert_array_equal(out[:, 2], face)
    np.testing.assert_allclose(out[:, 0], s, rtol=0, atol=2 * EPS32)
    np.testing.assert_allclose(out[:, 1], t, rtol=0, atol=2 * EPS32)
    # Round trip: cubemap_direction lands on the same face (exact ties may go either way).
    tie = is_tie(np.asarray(d, np.float64))
    assert np.all(out[~tie, 3] == 1)
    if is_llvmpipe:  # cubemap_face breaks ties as the sampler does
        faces = np.broadcast_to(np.arange(6, dtype=np.float32)[:, None, None, None], (6, 4, 4, 1))
        np.testing.assert_array_equal(
            glenv.sample_cube(ctx, faces, d, filter="nearest")[:, 0], out[:, 2]
        )


def ref_latlong(d: np.ndarray) -> np.ndarray:
    """(u, v) of fresnelfit's lat-long maps: u = atan2(x, -z) / 2 pi in [0, 1), v = acos(y) / pi.

    At the poles (x = z = 0) u is 0 (fresnelfit's choice; atan2(0, -0) would give 1/2).
    """
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    pole = (d[..., 0] == 0) & (d[..., 2] == 0)
    u = np.where(pole, 0.0, np.mod(np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi), 1.0))
    return np.stack([u, np.arccos(np.clip(d[..., 1], -1, 1)) / np.pi], axis=-1)


def ref_sphere(d: np.ndarray) -> np.ndarray:
    """GL_SPHERE_MAP's (s, t), for the normalized direction (x, y, z):

    m = 2 sqrt(x^2 + y^2 + (z + 1)^2), s = x / m + 1/2, t = y / m + 1/2.
    """
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    m = 2 * np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + (d[..., 2] + 1) ** 2)
    return np.stack([d[..., 0] / m + 0.5, d[..., 1] / m + 0.5], axis=-1)


@pytest.mark.gl
def test_glsl_latlong_and_sphere_texcoords(ctx, rng):
    """latlong.glsl and sphere.glsl against the formulas above, in float64.

    Tolerances: lat-long 2e-6 (GLSL atan/normalize on llvmpipe: 1e-6 observed); sphere map
    ``8 eps32 (1 + 1 / (1 + z))``: near -Z, ``z + 1`` cancels in float32.
    """
    d = np.concatenate([random_directions(rng, 5000), axis_directions()])
    d64 = np.asarray(d, np.float64)
    got = glenv.texcoords(ctx, d, "latlong")
    ref = ref_latlong(d64)
    du = np.abs(got[:, 0] - ref[:, 0])
    np.testing.assert_array_less(np.minimum(du, 1 - du), 2e-6)  # u is periodic
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=0, atol=2e-6)
    np.testing.assert_array_equal(got[:, 2], 0)
    # u = 0 is -Z, 1/4 is +X, 1/2 is +Z, 3/4 is -X; v = 0 is +Y.
    named = np.array([[0, 0, -1], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
    np.testing.assert_allclose(
        glenv.texcoords(ctx, named, "latlong")[:, :2],
        [[0, 0.5], [0.25, 0.5], [0.5, 0.5], [0.75, 0.5], [0, 0], [0, 1]],
        atol=1e-6,
    )
    n = d64 / np.linalg.norm(d64, axis=-1, keepdims=True)
    got = glenv.texcoords(ctx, d[n[:, 2] > -0.999], "sphere")
    ref = ref_sphere(d64[n[:, 2] > -0.999])
    tol = 8 * EPS32 * (1 + 1 / (1 + n[n[:, 2] > -0.999, 2]))
    assert np.all(np.abs(got[:, :2] - ref).max(axis=-1) <= tol)
    np.testing.assert_allclose(
        glenv.texcoords(ctx, [[0, 0, 1], [0, 0, -1], [1, 0, 0]], "sphere")[:, :2],
        [[0.5, 0.5], [1.0, 0.5], [0.5 + 0.5**1.5, 0.5]],
        atol=1e-6,
    )
    with pytest.raises(ValueError, match="kind must be one of"):
        glenv.texcoords(ctx, d, "octahedral")


@pytest.mark.gl
def test_jax_texcoords_match_glsl(ctx, rng):
    """fresnelfit.envmap's to_texcoords against the GLSL ports (face choice: no exact ties)."""
    envmap = jax_envmap()
    d = random_directions(rng, 5000)
    maps = {
        "cube": envmap.CubeMap(np.zeros((6, 4, 4, 1), np.float32)),
        "latlong": envmap.LatLong(np.zeros((4, 8, 1), np.float32)),
        "sphere": envmap.SphereMap(np.zeros((4, 4, 1), np.float32)),
        "hemisphere": envmap.Hemisphere(np.zeros((4, 4, 1), np.float32)),
        "dual_paraboloid": envmap.DualParaboloid(*(np.zeros((4, 4, 1), np.float32),) * 2),
    }
    for kind, m in maps.items():
        tc = m.to_texcoords(d)
        jx = np.stack([np.asarray(tc.s), np.asarray(tc.t), np.asarray(tc.layer)], axis=-1)
        gl = glenv.texcoords(ctx, d, kind)
        np.testing.assert_array_equal(gl[:, 2], jx[:, 2], err_msg=kind)
        ds = np.abs(gl[:, :2] - jx[:, :2])
        if kind == "latlong":
            ds[:, 0] = np.minimum(ds[:, 0], 1 - ds[:, 0])
        assert ds.max() <= 2e-6, f"{kind}: max |GLSL - JAX| = {ds.max():.3g}"


@pytest.mark.gl
def test_every_map_kind_samples_as_in_jax(ctx, rng):
    """GL lookups of every kind (sample_map: samplerCube, or sampler2DArray at the GLSL
    libraries' coordinates) against fresnelfit's, nearest and linear, rotated maps too.

    Nearest lookups pick the same texel (exactly equal values) except within float32 rounding
    of a texel boundary (at most 0.1% of random directions); linear ones agree to 1e-4 of the
    map's range (llvmpipe filters with float weights: ~1e-5 observed).
    """
    envmap = jax_envmap()
    d = random_directions(rng, 3000)
    src = envmap.CubeMap(rng.uniform(0, 1, (6, 8, 8, 3)).astype(np.float32))
    turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    for kind, res in (
        ("latlong", (12, 24)),
        ("cube", 10),
        ("dual_paraboloid", 12),
        ("sphere", 12),
        ("hemisphere", 12),
    ):
        for m in (envmap.resample(src, kind, res), envmap.resample(src, kind, res).rotate(turn)):
            near = glenv.sample_map(ctx, m, d, filter="nearest")
            assert near.shape == (3000, 3) and near.dtype == np.float32
            assert np.mean(np.any(near != np.asarray(m.sample(d, filter="nearest")), -1)) <= 1e-3
            lin = glenv.sample_map(ctx, m, d)
            np.testing.assert_allclose(
                lin, np.asarray(m.sample(d)), rtol=0, atol=1e-4, err_msg=kind
            )
    with pytest.raises(ValueError, match="fresnelfit's grid"):
        mitsuba = envmap.LatLong(np.ones((4, 8, 3), np.float32), convention="mitsuba")
        glenv.sample_map(ctx, mitsuba, d)
    with pytest.raises(ValueError, match="filter"):
        glenv.sample_map(ctx, src, d, filter="cubic")
    with pytest.raises(TypeError, match="environment map"):
        glenv.sample_map(ctx, np.ones((6, 4, 4, 3)), d)


def test_cubemap_library_has_no_version_line():
    for name in ("cubemap.glsl", "latlong.glsl", "sphere.glsl"):
        text = load_shader_source(name)
        assert not re.search(r"^\s*#\s*version", text, re.MULTILINE)  # in comments only
    src = load_shader_source("cubemap.glsl")
    for name in (
        "cubemap_face",
        "cubemap_face_st",
        "cubemap_st",
        "cubemap_direction",
        "cubemap_sample",
    ):
        assert f" {name}(" in src


# --------------------------------------------------------------------------------------------
# API: shapes, errors, GL state


@pytest.mark.gl
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_channels_and_batch_shapes(ctx, rng, channels):
    faces = random_faces(rng, 8, channels)
    d = random_directions(rng, 24).reshape(2, 3, 4, 3)
    for method in glenv.METHODS:
        got = glenv.sample_cube(ctx, faces, d, method=method)
        assert got.shape == (2, 3, 4, channels) and got.dtype == np.float32
        flat = glenv.sample_cube(ctx, faces, d.reshape(-1, 3), method=method)
        np.testing.assert_array_equal(got.reshape(-1, channels), flat)
    assert glenv.sample_cube(ctx, faces, np.zeros((0, 3))).shape == (0, channels)
    assert glenv.sample_cube(ctx, faces, [1.0, 0.0, 0.0]).shape == (channels,)


@pytest.mark.gl
def test_directions_are_scale_invariant(ctx, rng):
    faces = random_faces(rng, 16)
    d = random_directions(rng, 2000)
    a = glenv.sample_cube(ctx, faces, d, filter="nearest")
    for scale in (2.0**-140, 1e-20, 3.0, 1e30):  # subnormal to huge: scaled by powers of two
        b = glenv.sample_cube(ctx, faces, d.astype(np.float64) * scale, filter="nearest")
        if scale in (2.0**-140,):
            np.testing.assert_array_equal(a, b)  # exact power of two: the same float32 ratios
        else:
            assert np.mean(np.all(a == b, axis=-1)) > 0.99


@pytest.mark.gl
def test_many_passes(ctx, rng, monkeypatch):
    """Directions beyond one pass's size are split into several; results are the same."""
    faces = random_faces(rng, 8)
    d = random_directions(rng, 1000)
    one = glenv.sample_cube(ctx, faces, d)
    monkeypatch.setattr(_gl, "_MAX_PASS_SIDE", 7)  # 49 directions a pass: 21 passes
    # llvmpipe rounds the last bit differently at some pixel positions: allow an ulp of 1.
    np.testing.assert_allclose(glenv.sample_cube(ctx, faces, d), one, rtol=0, atol=EPS32)
    np.testing.assert_array_equal(
        glenv.sample_cube(ctx, faces, d, filter="nearest"),
        glenv.sample_cube(ctx, faces, d, filter="nearest", method="transform_feedback"),
    )


@pytest.mark.gl
def test_fragment_pass_steps(ctx, rng):
    faces = random_faces(rng, 8)
    d = random_directions(rng, 500)
    with glenv.GLCubeMap(ctx, faces) as cube, cube.fragment_pass(d, filter="nearest") as job:
        job.draw()
        first = job.read()
        np.testing.assert_array_equal(first, cube.sample(d, filter="nearest"))
        cube.sample(d, filter="linear")  # the pass keeps its own filter
        np.testing.assert_array_equal(job.run(), first)
    with pytest.raises(ValueError, match="released"):
        cube.sample(d)


@pytest.mark.gl
def test_bad_arguments_raise(ctx, rng):
    faces = random_faces(rng, 4)
    d = random_directions(rng, 5)
    cases = [
        (ValueError, "shape \\[6, N, N, C\\]", {"faces": faces[:5]}),
        (ValueError, "shape \\[6, N, N, C\\]", {"faces": faces[0]}),
        (ValueError, "must be square", {"faces": np.zeros((6, 4, 5, 3), np.float32)}),
        (ValueError, "1 to 4 channels", {"faces": np.zeros((6, 4, 4, 5), np.float32)}),
        (ValueError, "1 to 4 channels", {"faces": np.zeros((6, 4, 4, 0), np.float32)}),
        (TypeError, "real numbers", {"faces": faces.astype(np.complex64)}),
        (ValueError, "finite", {"faces": np.full((6, 2, 2, 1), np.nan)}),
        (ValueError, "\\[\\.\\.\\., 3\\]", {"directions": d[:, :2]}),
        (ValueError, "\\[\\.\\.\\., 3\\]", {"directions": 1.0}),
        (ValueError, "non-zero.*directions\\[1\\]", {"directions": [[1, 0, 0], [0, 0, 0]]}),
        (ValueError, "finite", {"directions": [[np.inf, 0, 0]]}),
        (TypeError, "real numbers", {"directions": np.array([[True, False, False]])}),
        (ValueError, "filter must be one of", {"filter": "cubic"}),
        (TypeError, "filter must be a str", {"filter": None}),
        (ValueError, "method must be one of", {"method": "compute"}),
        (ValueError, "lod must be a number or broadcast", {"lod": np.zeros(3)}),
        (ValueError, "finite", {"lod": np.nan}),
        (
            ValueError,
            "mipmaps\\[1\\] must have shape",
            {"lod": 1.0, "mipmaps": [faces[:, :2, :2], faces]},
        ),
        (ValueError, "at most 2 below level 0", {"lod": 1.0, "mipmaps": [faces[:, :2, :2]] * 3}),
        (ValueError, "mipmaps must be None, 'gl'", {"mipmaps": "box"}),
    ]
    for err, match, kw in cases:
        args = {"faces": faces, "directions": d, **kw}
        with pytest.raises(err, match=match):
            glenv.sample_cube(ctx, args.pop("faces"), args.pop("directions"), **args)
    with glenv.GLCubeMap(ctx, faces) as cube, pytest.raises(ValueError, match="lod needs mip"):
        cube.sample(d, lod=1.0)
    with pytest.raises(TypeError, match=r"moderngl\.Context"):
        glenv.sample_cube(None, faces, d)
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_gl_state_is_left_as_found(ctx, rng):
    import moderngl

    faces = random_faces(rng, 8)
    d = random_directions(rng, 300)
    ref = glenv.sample_cube(ctx, faces, d)
    # The caller's framebuffer and enable flags survive, and do not change the results.
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    ctx.enable(moderngl.BLEND | moderngl.CULL_FACE | moderngl.RASTERIZER_DISCARD)
    ctx.front_face = "cw"  # our full-screen triangle is counter-clockwise
    try:
        for method in glenv.METHODS:
            np.testing.assert_array_equal(glenv.sample_cube(ctx, faces, d, method=method), ref)
        assert ctx.fbo is fbo
        import ctypes

        is_enabled = _gl._gl_function("glIsEnabled", ctypes.c_ubyte, ctypes.c_uint)
        assert is_enabled(0x0BE2) == 1  # GL_BLEND
        assert is_enabled(0x0B44) == 1  # GL_CULL_FACE
    finally:
        ctx.enable_only(moderngl.NOTHING)
        ctx.front_face = "ccw"
    # A released framebuffer left bound breaks neither the lookups nor later framebuffers.
    fbo.release()
    np.testing.assert_array_equal(glenv.sample_cube(ctx, faces, d), ref)
    assert ctx.error == "GL_NO_ERROR"
    rbo = ctx.renderbuffer((1, 1))
    other = ctx.framebuffer(color_attachments=[rbo])
    assert ctx.error == "GL_NO_ERROR"
    other.release()
    rbo.release()
    # A pending error is reported, not silently drawn over.
    ctx.detect_framebuffer(0).use()
    prog = ctx.program(vertex_shader="#version 330 core\nvoid main() { gl_Position = vec4(0); }")
    vao = ctx.vertex_array(prog, [])
    vao.render(moderngl.POINTS, vertices=1)  # no framebuffer: GL_INVALID_FRAMEBUFFER_OPERATION
    vao.release()
    prog.release()
    with pytest.raises(GLError, match="pending"):
        glenv.sample_cube(ctx, faces, d)
    np.testing.assert_array_equal(glenv.sample_cube(ctx, faces, d), ref)


@pytest.mark.gl
def test_objects_are_released(ctx, rng):
    """Every GL object made is released explicitly: none reaches moderngl's garbage list.

    In ``gc_mode = "context_gc"`` moderngl puts the GL handle of every collected wrapper on
    ``ctx.objects``; a handle still valid there was never released.
    """
    import gc

    import moderngl

    faces = random_faces(rng, 8)
    d = random_directions(rng, 100)
    old_mode = ctx.gc_mode
    ctx.gc_mode = "context_gc"
    try:
        glenv.sample_cube(ctx, faces, d, lod=1.0)
        glenv.sample_cube(ctx, faces, d, method="transform_feedback")
        glenv.sample_cube(ctx, faces, d, lod=0.5, mipmaps=[faces[:, ::2, ::2]])
        glenv.texcoords(ctx, d, "sphere")
        with glenv.GLCubeMap(ctx, faces) as cube, cube.fragment_pass(d) as job:
            job.run()
        cube.release()  # idempotent
        with pytest.raises(ValueError, match="directions"):  # fails after allocating nothing
            glenv.sample_cube(ctx, faces, np.zeros((2, 3)))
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


# --------------------------------------------------------------------------------------------
# fresnelfit.envmap.CubeMap (JAX) against GL


def jax_envmap():
    return pytest.importorskip("fresnelfit.envmap")


@pytest.mark.gl
def test_jax_cubemap_matches_gl_nearest(ctx, rng):
    """Identical texels at random directions, exact-tie edges and corners, and beside them."""
    envmap = jax_envmap()
    n = 32
    faces = random_faces(rng, n)
    m = envmap.CubeMap(faces)
    random_d = np.concatenate([random_directions(rng, 20_000), axis_directions()])
    edge_d = edge_and_corner_directions()
    for name, d in (("random", random_d), ("edges and corners", edge_d)):
        gl = glenv.sample_cube(ctx, faces, d, filter="nearest")
        jx = np.asarray(m.sample(d, filter="nearest"))
        _, ambiguous = ref_nearest(faces, d)  # rounding-ambiguous: either texel is right
        same = np.all(gl == jx, axis=-1)
        bad = np.flatnonzero(~same & ~ambiguous)
        if bad.size:
            d64 = np.asarray(d, np.float64)
            tie = is_tie(d64)
            lines = [
                f"  direction {d[b]}{' (exact tie)' if tie[b] else ''}: GL face "
                f"{_find_texel(faces, gl[b])} value {gl[b]}, JAX face {_find_texel(faces, jx[b])}"
                f" value {jx[b]}  [(face, row, col)]"
                for b in [*bad[~tie[bad]][:4], *bad[tie[bad]][:4]]
            ]
            pytest.fail(
                f"{name}: JAX nearest differs from GL at {bad.size} of {len(d)} directions, "
                f"{int(tie[bad].sum())} of them exact ties of |components| (not counting "
                f"{int(ambiguous.sum())} rounding-ambiguous ones):\n" + "\n".join(lines)
            )


def _find_texel(faces, value):
    hit = np.argwhere(np.all(faces == value, axis=-1))
    return tuple(int(v) for v in hit[0]) if len(hit) else None


@pytest.mark.gl
def test_jax_cubemap_matches_gl_linear(ctx, rng):
    """Bilinear (seams and corners included) and trilinear lookups agree within linear_atol."""
    envmap = jax_envmap()
    n = 32
    faces = random_faces(rng, n)
    d = np.concatenate(
        [random_directions(rng, 20_000), edge_and_corner_directions(), axis_directions()]
    )
    m = envmap.CubeMap(faces)
    gl = glenv.sample_cube(ctx, faces, d, filter="linear")
    jx = np.asarray(m.sample(d, filter="linear"))
    err = np.abs(gl - jx).max(axis=-1)
    worst = int(err.argmax())
    assert err[worst] <= linear_atol(n), (
        f"max |JAX - GL| = {err[worst]:.3g} at direction {d[worst]}: "
        f"GL {gl[worst]}, JAX {jx[worst]}"
    )
    # Trilinear: JAX's box mip chain uploaded to GL, so only the sampling is compared; and
    # GL's own glGenerateMipmap chain, the same 2x2 averages for a power-of-two N (for odd
    # level sizes Mesa's bilinear-blit mipmaps and JAX's area-weighted box differ: 0.26 at 3->1).
    mm = m.with_mipmaps(weighting="box")
    levels = [np.asarray(level) for level in mm.levels]
    assert len(levels) == 6
    lods = rng.uniform(0, 5, len(d)).astype(np.float32)
    jx = np.asarray(mm.sample(d, lod=lods))
    for mipmaps in (levels[1:], "gl"):
        gl = glenv.sample_cube(ctx, faces, d, lod=lods, mipmaps=mipmaps)
        err = np.abs(gl - jx).max(axis=-1)
        worst = int(err.argmax())
        what = "JAX levels" if mipmaps != "gl" else "GL-built levels"
        assert err[worst] <= linear_atol(n), (
            f"trilinear ({what}): max |JAX - GL| = {err[worst]:.3g} at direction {d[worst]}, "
            f"lod {lods[worst]}: GL {gl[worst]}, JAX {jx[worst]}"
        )
    # Nearest within levels, linear between them (GL_NEAREST_MIPMAP_LINEAR).
    jx = np.asarray(mm.sample(d, lod=lods, filter="nearest"))
    gl = glenv.sample_cube(ctx, faces, d, lod=lods, mipmaps=levels[1:], filter="nearest")
    ok = ~ref_nearest(faces, d)[1] & ~is_tie(np.asarray(d, np.float64))
    err = np.abs(gl - jx).max(axis=-1)[ok]
    assert err.max() <= linear_atol(n), f"nearest-mipmap-linear: max |JAX - GL| = {err.max():.3g}"
