"""Environment maps: each parameterization against its reference formula, and shared behaviour."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fresnelfit import envmap as E

KINDS = ["latlong", "cube", "dual_paraboloid", "sphere", "hemisphere"]
RES = {"latlong": 64, "cube": 32, "dual_paraboloid": 64, "sphere": 96, "hemisphere": 64}


def sh_field(d):
    """A smooth radiance field: real spherical harmonics of bands 0-2 (3 channels)."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return jnp.stack(
        [
            1.0 + 0.5 * x + 0.3 * y * z,
            0.5 + 0.2 * z + 0.1 * (3 * y * y - 1),
            0.25 + 0.1 * x * y - 0.05 * (x * x - z * z),
        ],
        axis=-1,
    )


def random_directions(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def in_domain(kind, d, *, accurate=False):
    """Directions each map represents faithfully: the hemisphere's y >= 0; the sphere map away
    from its singular point -Z, where the rim compresses every azimuth into one point.

    With ``accurate``, also where bilinear reconstruction has its usual accuracy: the sphere
    map's texels span 1 / cos(theta_r / 2) times more angle towards the rim (3x at z = -0.8),
    and the lat-long map clamps v at the poles (no filtering across them), which costs
    ~|grad f| * (half a row) inside the first and last rows."""
    d = np.asarray(d)
    keep = np.ones(d.shape[:-1], bool)
    if kind == "hemisphere":
        keep = d[..., 1] >= 0
    if kind == "sphere":
        keep = d[..., 2] > (-0.8 if accurate else -0.98)
    if kind == "latlong" and accurate:
        keep = np.abs(d[..., 1]) < np.cos(np.pi / RES["latlong"])
    return keep


@pytest.fixture(scope="module")
def maps():
    return {k: E.from_function(k, sh_field, RES[k], supersample=2) for k in KINDS}


# --------------------------------------------------------------------------------------------
# Reference formulas (written from the README / CONVENTIONS, independently of the classes)

GL_TABLE = {  # face: (sc, tc, ma) as functions of r
    0: (lambda r: -r[2], lambda r: -r[1], lambda r: r[0]),
    1: (lambda r: r[2], lambda r: -r[1], lambda r: r[0]),
    2: (lambda r: r[0], lambda r: r[2], lambda r: r[1]),
    3: (lambda r: r[0], lambda r: -r[2], lambda r: r[1]),
    4: (lambda r: r[0], lambda r: -r[1], lambda r: r[2]),
    5: (lambda r: -r[0], lambda r: -r[1], lambda r: r[2]),
}


def gl_cube_reference(r):
    r = np.asarray(r, np.float64)
    a = np.abs(r)
    # Exact ties: z, then y (llvmpipe's choice; GL leaves it to the implementation).
    axis = 2 if a[2] >= a[0] and a[2] >= a[1] else (1 if a[1] >= a[0] else 0)
    face = 2 * axis + (r[axis] < 0)
    sc, tc, ma = (f(r) for f in GL_TABLE[face])
    return face, (sc / abs(ma) + 1) / 2, (tc / abs(ma) + 1) / 2


def cube_edge_and_corner_directions():
    dirs = []
    for sx in (-1, 1):  # corners
        for sy in (-1, 1):
            for sz in (-1, 1):
                dirs.append((sx, sy, sz))
    for axis in range(3):  # edge midpoints and points along the edges
        for a in (-1, 1):
            for b in (-1, 1):
                for u in (-0.7, 0.0, 0.3):
                    v = [0.0, 0.0, 0.0]
                    v[axis] = u
                    others = [k for k in range(3) if k != axis]
                    v[others[0]], v[others[1]] = a, b
                    dirs.append(tuple(v))
    for axis in range(3):  # face centres
        for a in (-1, 1):
            v = [0.0, 0.0, 0.0]
            v[axis] = a
            dirs.append(tuple(v))
    return np.array(dirs, np.float32)


def test_cube_face_and_texcoords_match_gl_table():
    m = E.CubeMap(np.zeros((6, 4, 4, 1)))
    dirs = np.concatenate([random_directions(5000), cube_edge_and_corner_directions()])
    tc = m.to_texcoords(dirs)
    for i, r in enumerate(dirs):
        face, s, t = gl_cube_reference(r)
        assert int(tc.layer[i]) == face, r
        assert float(tc.s[i]) == pytest.approx(s, abs=1e-6)
        assert float(tc.t[i]) == pytest.approx(t, abs=1e-6)


def test_cube_texel_centres_follow_gl_upload_layout():
    # faces[k][i, j] has its centre at t = (i + 1/2)/N, s = (j + 1/2)/N on face k.
    n = 4
    faces = np.arange(6 * n * n, dtype=np.float32).reshape(6, n, n, 1)
    m = E.CubeMap(faces)
    dirs = np.asarray(m.texel_directions())
    for k in range(6):
        for i in range(n):
            for j in range(n):
                face, s, t = gl_cube_reference(dirs[k, i, j])
                assert face == k
                assert (s, t) == pytest.approx(((j + 0.5) / n, (i + 0.5) / n), abs=1e-6)
    got = m.sample(dirs.reshape(-1, 3), filter="nearest").reshape(faces.shape)
    np.testing.assert_array_equal(got, faces)


def test_latlong_azimuth_and_rows():
    m = E.LatLong(np.zeros((8, 16, 1)))
    tc = m.to_texcoords(
        np.array([[0, 0, -1], [1, 0, 0], [0, 0, 1], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], np.float32)
    )
    np.testing.assert_allclose(tc.s[:4], [0.0, 0.25, 0.5, 0.75], atol=1e-6)
    np.testing.assert_allclose(tc.t, [0.5, 0.5, 0.5, 0.5, 0.0, 1.0], atol=1e-6)
    d = np.asarray(m.texel_directions())[0]
    assert np.all(d[0, :, 1] > 0.98)  # row 0 at +Y (cos(pi / 16) = 0.981)
    theta = np.arccos(np.clip(d[:, 0, 1], -1, 1))
    np.testing.assert_allclose(theta, np.pi * (np.arange(8) + 0.5) / 8, atol=1e-6)


def test_dual_paraboloid_matrices_equal_closed_form():
    d = random_directions(2000)
    m = E.DualParaboloid(np.zeros((8, 8, 1)), np.zeros((8, 8, 1)))
    tc = m.to_texcoords(d)
    x, y, z = d.T.astype(np.float64)
    front = z >= 0
    s = np.where(front, 0.5 - x / (2 * (1 + z)), 0.5 + x / (2 * (1 - z)))
    t = np.where(front, 0.5 - y / (2 * (1 + z)), 0.5 + y / (2 * (1 - z)))
    np.testing.assert_array_equal(tc.layer, (~front).astype(np.int32))
    np.testing.assert_allclose(tc.s, s, atol=1e-6)
    np.testing.assert_allclose(tc.t, t, atol=1e-6)
    # The matrices themselves, multiplied out by hand: (s, t, 1, 1) after the divide.
    a, p, s_mat = E.paraboloid_matrices((0, 0, 1))
    h = a @ p @ s_mat @ np.array([0.3, -0.2, 0.5, 1.0])
    np.testing.assert_allclose(h / h[3], [0.5 - 0.3 / 3, 0.5 + 0.2 / 3, 1, 1])
    # On the rim the halves meet mirrored: s -> 1 - s, t -> 1 - t.
    rim = np.array([[0.6, 0.8, 0.0]], np.float32)
    f = E.DualParaboloid._to_texcoords(jnp.asarray(rim))
    b = E.DualParaboloid._to_texcoords(
        jnp.asarray(rim * np.array([1, 1, -0.0], np.float32) - np.array([0, 0, 1e-9], np.float32))
    )
    assert int(f.layer[0]) == 0 and int(b.layer[0]) == 1
    np.testing.assert_allclose([f.s[0], f.t[0]], [1 - b.s[0], 1 - b.t[0]], atol=1e-6)


def test_sphere_map_matches_gl_formula():
    d = random_directions(2000)
    d = d[d[:, 2] > -0.99]
    tc = E.SphereMap(np.zeros((8, 8, 1))).to_texcoords(d)
    x, y, z = d.T.astype(np.float64)
    m = 2 * np.sqrt(x * x + y * y + (z + 1) ** 2)
    np.testing.assert_allclose(tc.s, x / m + 0.5, atol=1e-6)
    np.testing.assert_allclose(tc.t, y / m + 0.5, atol=1e-6)
    centre = E.SphereMap(np.zeros((8, 8, 1))).to_texcoords(np.array([0, 0, 1.0]))
    assert (float(centre.s), float(centre.t)) == (0.5, 0.5)


def test_hemisphere_is_equidistant():
    m = E.Hemisphere(np.zeros((8, 8, 1)))
    theta = np.linspace(0, np.pi / 2, 7)
    for phi in (0.0, 1.0, 2.5, -2.0):
        d = np.stack([np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)], -1)
        tc = m.to_texcoords(d.astype(np.float32))
        rho = np.hypot(2 * np.asarray(tc.s) - 1, 2 * np.asarray(tc.t) - 1)
        np.testing.assert_allclose(rho, theta / (np.pi / 2), atol=1e-6)
        # +X along columns, +Z along rows.
        np.testing.assert_allclose(
            np.arctan2(2 * np.asarray(tc.t[1:]) - 1, 2 * np.asarray(tc.s[1:]) - 1), phi, atol=1e-5
        )
    # Below the horizon: clamped to the horizon in the same azimuth.
    below = m.to_texcoords(np.array([[0.6, -0.5, 0.8]], np.float32))
    horizon = m.to_texcoords(np.array([[0.6, 0.0, 0.8]], np.float32))
    np.testing.assert_allclose([below.s, below.t], [horizon.s, horizon.t], atol=1e-6)


# --------------------------------------------------------------------------------------------
# Round trips, aimed at the hard places


def _edge_cases():
    c = cube_edge_and_corner_directions()
    poles = np.array([[0, 1, 0], [0, -1, 0], [1e-7, 1, 0], [0, -1, 1e-7]], np.float32)
    rim = np.array([[1, 0, 0], [0, 1, 0], [0.6, 0.8, 1e-7], [0.6, 0.8, -1e-7]], np.float32)
    seam = np.array([[-1e-7, 0.3, -1], [1e-7, 0.3, -1], [0, 0, -1]], np.float32)
    return np.concatenate([c, poles, rim, seam])


@pytest.mark.parametrize("kind", KINDS)
def test_round_trip_on_edges(kind, maps):
    m = maps[kind]
    d = _edge_cases()
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    back = np.asarray(m.from_texcoords(*m.to_texcoords(d)))
    keep = in_domain(kind, d)
    err = np.linalg.norm(back - d, axis=-1)[keep]
    # float32: the mappings are well conditioned in their domains, a few ulps of each step.
    assert err.max() < 3e-6, (kind, err.max())


unit3 = st.tuples(*(st.floats(-1, 1) for _ in range(3))).filter(
    lambda v: 1e-3 < math.sqrt(sum(x * x for x in v))
)
near_edge = st.builds(
    lambda base, eps: tuple(b + e for b, e in zip(base, eps, strict=True)),
    st.sampled_from([tuple(v) for v in _edge_cases()]),
    st.tuples(*(st.floats(-1e-3, 1e-3) for _ in range(3))),
).filter(lambda v: 1e-3 < math.sqrt(sum(x * x for x in v)))

_ROUND_TRIP = {
    k: jax.jit(lambda d, k=k: E.map_class(k)._from_texcoords(*E.map_class(k)._to_texcoords(d)))
    for k in KINDS
}


@given(st.one_of(unit3, near_edge))
def test_round_trip_property(v):
    d = np.array(v, np.float32)
    d = d / np.linalg.norm(d)
    for kind in KINDS:
        if not in_domain(kind, d):
            continue
        back = np.asarray(_ROUND_TRIP[kind](jnp.asarray(d)))
        assert np.linalg.norm(back - d) < 3e-6, kind


# --------------------------------------------------------------------------------------------
# Solid angles


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("res", [1, 5, 64, 257])
def test_solid_angles_sum_to_sphere(kind, res):
    cls = E.map_class(kind)
    total = float(np.sum(cls._solid_angles(*E.convert._shape(cls, res))))
    want = 2 * np.pi if kind == "hemisphere" else 4 * np.pi
    assert total == pytest.approx(want, rel=1e-12)
    m = E.from_function(kind, lambda d: jnp.ones((*d.shape[:-1], 1)), min(res, 64))
    assert float(jnp.sum(m.solid_angles())) == pytest.approx(want, rel=1e-5)  # float32


@pytest.mark.parametrize("kind", KINDS)
def test_texel_solid_angle_is_integral_of_jacobian(kind):
    """Independent check: integrate |d(dir)/ds x d(dir)/dt| (autodiff of from_texcoords) over a
    few texels with a dense midpoint rule and compare with the closed-form/quadrature value."""
    n = 8
    m = E.from_function(kind, lambda d: jnp.ones((*d.shape[:-1], 1)), n)
    omega = np.asarray(m.solid_angles())
    h, w = m.resolution
    cls = E.map_class(kind)

    def density(s, t, layer):
        def f(st):
            return cls._from_texcoords(st[0], st[1], layer)

        jac = jax.jacfwd(f)(jnp.array([s, t]))
        return jnp.linalg.norm(jnp.cross(jac[:, 0], jac[:, 1]))

    dens = jax.jit(jax.vmap(density, in_axes=(0, 0, None)), static_argnums=())
    k = 64  # sub-points per texel side: midpoint error ~ (1/64)^2 of the density's curvature
    for layer, i, j in [(0, 0, 0), (0, 3, 5), (m.num_layers - 1, 7, 2), (0, 4, 4), (0, 1, 6)]:
        sub = (np.arange(k) + 0.5) / k
        ss, tt = np.meshgrid((j + sub) / w, (i + sub) / h)
        s, t = ss.ravel(), tt.ravel()
        if kind in ("dual_paraboloid", "sphere", "hemisphere"):
            inside = (2 * s - 1) ** 2 + (2 * t - 1) ** 2 <= 1
        else:
            inside = np.ones_like(s, bool)
        vals = (
            np.asarray(dens(jnp.asarray(s, jnp.float32), jnp.asarray(t, jnp.float32), layer))
            * inside
        )
        want = vals.mean() / (h * w)
        # Rim texels: the midpoint rule's in/out test resolves the circle to 1/64 of a texel.
        tol = 2e-2 if inside.any() and not inside.all() else 2e-4
        assert omega[layer, i, j] == pytest.approx(want, rel=tol, abs=1e-7), (layer, i, j)


# --------------------------------------------------------------------------------------------
# Sampling, conversion and mip chains


@pytest.mark.parametrize("kind", KINDS)
def test_sample_reproduces_smooth_field(kind, maps):
    d = random_directions(4000, seed=1)
    keep = in_domain(kind, d, accurate=True)
    got = np.asarray(maps[kind].sample(d))[keep]
    want = np.asarray(sh_field(jnp.asarray(d)))[keep]
    # Bilinear interpolation of a band-2 field at these resolutions (texels of 3-6 degrees,
    # h ~ 0.05-0.1 rad): ~h^2 |f''| / 8 plus the same again from averaging 2x2 sub-samples per
    # texel, a few 1e-3; measured 1e-3 to 5e-3 (hemisphere, at the rim).
    assert np.max(np.abs(got - want)) < 6e-3


@pytest.mark.parametrize("kind", KINDS)
def test_resample_between_all_kinds(kind, maps):
    d = random_directions(3000, seed=2)
    for src_kind, src in maps.items():
        out = E.resample(src, kind, RES[kind], supersample=2)
        assert type(out) is E.map_class(kind)
        keep = in_domain(kind, d, accurate=True) & in_domain(src_kind, d, accurate=True)
        err = np.abs(np.asarray(out.sample(d)) - np.asarray(sh_field(jnp.asarray(d))))[keep]
        # Two bilinear reconstructions in a row: twice the single-map bound.
        assert err.max() < 1.2e-2, (src_kind, kind, err.max())


@pytest.mark.parametrize("kind", KINDS)
def test_mips_preserve_integral_and_mean(kind, maps):
    m = maps[kind].with_mipmaps()
    assert m.levels[-1].shape[1] == 1
    base = np.asarray(m.mean_radiance(0))
    for level in range(1, m.num_levels):
        # Solid-angle weighting preserves the integral of radiance (sizes halve exactly here);
        # 1e-5: float32 sums over up to 2e4 texels.
        np.testing.assert_allclose(m.mean_radiance(level), base, rtol=1e-5)
    box = maps[kind].with_mipmaps(weighting="box")
    for level in range(box.num_levels):
        np.testing.assert_allclose(
            box.levels[level].mean(axis=(0, 1, 2)),
            maps[kind].levels[0].mean(axis=(0, 1, 2)),
            rtol=1e-5,
        )


def test_trilinear_blends_levels_and_is_differentiable():
    m = E.from_function("cube", sh_field, 16).with_mipmaps()
    d = random_directions(50, seed=3)
    l1, l2 = m.sample(d, lod=1.0), m.sample(d, lod=2.0)
    np.testing.assert_allclose(m.sample(d, lod=1.25), 0.75 * l1 + 0.25 * l2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m.sample(d, lod=99.0), m.sample(d, lod=m.num_levels - 1.0))
    g = jax.grad(lambda lod: m.sample(d, lod=lod).sum())(1.3)
    np.testing.assert_allclose(g, (l2 - l1).sum(), rtol=1e-3)  # float32 sums of 150 terms


def test_cube_is_seamless_across_edges_and_corners():
    m = E.from_function("cube", sh_field, 8)
    # Pairs of directions a hair apart on either side of each edge and at each corner: a
    # seamless sampler is continuous there (a clamped one jumps by ~a texel's variation).
    eps = 1e-4
    base = cube_edge_and_corner_directions()[: 8 + 36]
    offsets = np.array([[eps, 0, 0], [0, eps, 0], [0, 0, eps]], np.float32)
    for b in base:
        vals = [np.asarray(m.sample(b + o * s)) for o in offsets for s in (-1, 1)]
        assert np.ptp(np.stack(vals), axis=0).max() < 1e-3, b


def test_nearest_and_linear_at_texel_centres():
    rng = np.random.default_rng(0)
    for m in (
        E.CubeMap(rng.random((6, 5, 5, 2))),
        E.LatLong(rng.random((5, 10, 2))),
        E.DualParaboloid(rng.random((6, 6, 2)), rng.random((6, 6, 2))),
    ):
        # Only texels inside the map's domain are reachable (a paraboloid texel outside its
        # disk holds the field continued past the rim, which lookups read from the other half).
        s, t, _ = (np.asarray(a).reshape(-1) for a in m._grid(0))
        inside = (2 * s - 1) ** 2 + (2 * t - 1) ** 2 < 1 if m.kind == "dual_paraboloid" else s >= 0
        d = np.asarray(m.texel_directions()).reshape(-1, 3)[inside]
        tex = np.asarray(m.levels[0]).reshape(-1, 2)[inside]
        np.testing.assert_array_equal(m.sample(d, filter="nearest"), tex)
        np.testing.assert_allclose(m.sample(d), tex, atol=2e-6)  # bilinear weights ~(1, 0)


def test_gradients_with_respect_to_image_and_directions():
    m = E.from_function("cube", sh_field, 8)
    d = jnp.asarray(random_directions(64, seed=4))
    # Bilinear weights sum to one: d(sum of samples)/d(texels) sums to the number of samples.
    g = jax.grad(lambda lv: E.CubeMap(lv).sample(d).sum())(m.faces)
    assert float(g.sum()) == pytest.approx(64 * 3, rel=1e-5)
    for kind in KINDS:
        mk = E.from_function(kind, sh_field, 16)
        gd = jax.grad(lambda x, mk=mk: mk.sample(x).sum())(d)
        assert np.all(np.isfinite(gd)), kind
        edge = jnp.asarray(_edge_cases() / np.linalg.norm(_edge_cases(), axis=1, keepdims=True))
        ge = jax.grad(lambda x, mk=mk: mk.sample(x).sum())(edge)
        assert np.all(np.isfinite(ge)), kind


def test_jit_and_vmap_match_eager(maps):
    d = random_directions(20, seed=5)
    for m in maps.values():
        eager = m.sample(d)
        np.testing.assert_allclose(jax.jit(lambda mm, x: mm.sample(x))(m, d), eager, atol=1e-6)
        np.testing.assert_allclose(jax.vmap(m.sample)(d), eager, atol=1e-6)
        assert m.sample(d.reshape(4, 5, 3)).shape == (4, 5, 3)


def test_rotation_turns_the_field():
    angle = 0.7
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    m = E.from_function("latlong", sh_field, 64)
    turned = m.rotate(rot)
    d = random_directions(500, seed=6)
    np.testing.assert_allclose(turned.sample(d @ rot.T), m.sample(d), atol=1e-5)
    # from_function with a rotated frame stores the same radiance in world space.
    framed = E.from_function("cube", sh_field, 32, rotation=rot)
    err = np.abs(np.asarray(framed.sample(d)) - np.asarray(sh_field(jnp.asarray(d))))
    assert err.max() < 6e-3  # as test_sample_reproduces_smooth_field


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: E.CubeMap(np.zeros((5, 4, 4, 3))), ValueError, r"\[6, N, N, C\]"),
        (lambda: E.CubeMap(np.zeros((6, 4, 3, 3))), ValueError, r"\[6, N, N, C\]"),
        (lambda: E.LatLong(np.zeros((4, 8))), ValueError, "3 dimensions"),
        (lambda: E.LatLong(np.zeros((0, 8, 3))), ValueError, "empty"),
        (lambda: E.LatLong(np.array([[["a"]]])), TypeError, "real numbers"),
        (lambda: E.SphereMap(np.zeros((4, 5, 3))), ValueError, "square"),
        (lambda: E.DualParaboloid(np.zeros((4, 4, 3)), np.zeros((5, 5, 3))), ValueError, "same"),
        (lambda: E.LatLong(np.zeros((4, 8, 1)), rotation=np.eye(2)), ValueError, "3x3"),
        (lambda: E.LatLong(np.zeros((4, 8, 1)), rotation=2 * np.eye(3)), ValueError, "rotation"),
        (
            lambda: E.LatLong(np.zeros((4, 8, 1))).sample(np.ones((2, 3)), filter="cubic"),
            ValueError,
            "filter",
        ),
        (
            lambda: E.LatLong(np.zeros((4, 8, 1))).sample(np.zeros((2, 2))),
            ValueError,
            r"\[\.\.\., 3\]",
        ),
        (lambda: E.LatLong(np.zeros((4, 8, 1))).sample(np.zeros((2, 3))), ValueError, "non-zero"),
        (
            lambda: E.LatLong(np.zeros((4, 8, 1))).sample(np.ones((1, 3)), lod=1.0),
            ValueError,
            "with_mipmaps",
        ),
        (lambda: E.from_function("octahedral", sh_field, 8), ValueError, "kind must be"),
        (lambda: E.from_function("cube", sh_field, 0), ValueError, "size"),
        (lambda: E.from_function("cube", sh_field, 8, supersample=0), ValueError, "supersample"),
        (lambda: E.from_function("cube", lambda d: d[..., 0], 8), ValueError, r"\[\.\.\., C\]"),
        (lambda: E.resample(np.zeros(3), "cube", 8), TypeError, "environment map"),
        (lambda: E.LatLong(np.zeros((4, 8, 1))).solid_angles(level=3), ValueError, "level"),
        (
            lambda: E.CubeMap(np.zeros((6, 4, 4, 1))).from_texcoords(0.5, 0.5, 6),
            ValueError,
            r"layer must hold integers in \[0, 5\]",
        ),
        (
            lambda: E.CubeMap(np.zeros((6, 4, 4, 1))).from_texcoords(0.5, 0.5, 1.5),
            ValueError,
            "layer",
        ),
        (lambda: E.LatLong(np.zeros((4, 8, 1))).from_texcoords(np.nan, 0.5), ValueError, "s "),
        (lambda: E.LatLong(np.zeros((4, 8, 1))).from_texcoords(0.5, np.inf), ValueError, "t "),
        (
            lambda: E.LatLong(np.full((4, 8, 1), np.nan)),
            ValueError,
            r"finite radiance .*; got NaN or Inf in 32 of 32 values \(first at index \(0, 0, 0\)\)",
        ),
        (
            lambda: E.CubeMap(
                np.ones((6, 4, 4, 1)) * np.array([1, 1, 1, 1, np.inf, 1])[:, None, None, None]
            ),
            ValueError,
            r"first at index \(4, 0, 0, 0\)",
        ),
        (
            lambda: E.LatLong(np.ones((4, 8, 1))).with_mipmaps().sample(np.ones(3), lod=np.nan),
            ValueError,
            "lod",
        ),
        (lambda: E.paraboloid_matrices((0, 0, 0)), ValueError, "non-zero"),
        (lambda: E.paraboloid_matrices((0, 0, 2)), ValueError, "unit vectors"),
        (lambda: E.paraboloid_matrices(np.eye(3)), ValueError, "one 3-vector"),
    ],
)
def test_invalid_input(call, exc, match):
    with pytest.raises(exc, match=match):
        call()


def test_lod_is_clamped_as_gl_clamps_it():
    """lod below 0 reads the base level and above the last reads the last, as GL's clamp to
    GL_TEXTURE_BASE_LEVEL / MAX_LEVEL does; the values come from the levels themselves."""
    m = E.LatLong(np.random.default_rng(3).random((8, 16, 2)).astype(np.float32)).with_mipmaps()
    d = np.array([[0.3, 0.5, -0.8], [0.0, -1.0, 0.0]], np.float32)
    top, last = m.num_levels - 1, m.num_levels - 1
    np.testing.assert_array_equal(m.sample(d, lod=-3.0), m.sample(d, lod=0.0))
    np.testing.assert_array_equal(m.sample(d, lod=top + 5.0), m.sample(d, lod=float(last)))
    assert not np.array_equal(m.sample(d, lod=0.0), m.sample(d, lod=float(last)))


def test_sphere_map_near_its_singular_point():
    # Towards -Z the sphere map's rim compresses whole circles of directions: a direction at
    # angle delta from -Z sits 1 - rho ~ delta^2 / 8 inside the rim, so float32 rounding of
    # (s, t) moves it by ~eps / (delta / 4).  The round trip is held to 8 eps / delta (+1e-6).
    eps = float(np.finfo(np.float32).eps)
    phi = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    for delta in (0.2, 1e-1, 1e-2, 3e-3, 1e-3):
        d = np.stack(
            [
                np.sin(delta) * np.cos(phi),
                np.sin(delta) * np.sin(phi),
                -np.cos(delta) * np.ones_like(phi),
            ],
            -1,
        ).astype(np.float32)
        back = np.asarray(_ROUND_TRIP["sphere"](jnp.asarray(d)))
        assert np.linalg.norm(back - d, axis=1).max() < 1e-6 + 8 * eps / delta, delta
    # -Z itself maps onto the rim and back to -Z, with finite gradients.
    m = E.SphereMap(np.ones((8, 8, 1)))
    tc = m.to_texcoords(np.array([0, 0, -1.0], np.float32))
    assert (float(tc.s), float(tc.t)) == (1.0, 0.5)
    np.testing.assert_allclose(m.from_texcoords(tc.s, tc.t), [0, 0, -1], atol=1e-7)
    g = jax.grad(lambda v: m.sample(v).sum())(jnp.array([0.0, 0.0, -1.0]))
    assert np.all(np.isfinite(g))
