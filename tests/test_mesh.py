"""Meshes: validation, generators (topology, orientation, volumes), normals, transforms, files.

Topology and geometry are checked with helpers written here in NumPy (edge counts, Euler
characteristic, divergence-theorem volume, welding by position with a KD-tree), not with the
functions under test; the OBJ files are parsed here independently of trimesh.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fresnelfit import mesh
from fresnelfit.envmap import LatLong
from fresnelfit.mesh import Mesh

DATA = Path(__file__).parent / "data" / "meshes"

# ---- independent helpers ---------------------------------------------------------------------


def arrays(m: Mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces)


def face_normals(v, f):
    """Unnormalized (v1 - v0) x (v2 - v0): twice the area times the unit normal."""
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def signed_volume(v, f):
    """Divergence theorem: sum of det[v0, v1, v2] / 6; positive for a closed outward mesh."""
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6)


def weld(v, f, tol=1e-6):
    """Merge vertices closer than tol; return (positions, faces) of the welded mesh."""
    pairs = cKDTree(v).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(v),) * 2)
    _, label = connected_components(graph, directed=False)
    pos = np.zeros((label.max() + 1, 3))
    pos[label] = v
    return pos, label[f]


def check_closed_and_oriented(f):
    """Every edge in exactly 2 faces, traversed once in each direction (consistent winding)."""
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    _, counts = np.unique(directed, axis=0, return_counts=True)
    assert counts.max() == 1, "a directed edge is used twice: inconsistent winding"
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2), f"edges not shared by exactly 2 faces: {np.bincount(counts)}"


def euler_characteristic(f):
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    return len(np.unique(f)) - len(edges) + len(f)


def parse_obj(path):
    """Positions, texture coordinates and polygons (lists of (v, vt) 0-based pairs) of an OBJ."""
    v, vt, polys = [], [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            corners = [c.split("/") for c in parts[1:]]
            polys.append(
                [(int(c[0]) - 1, int(c[1]) - 1 if len(c) > 1 and c[1] else -1) for c in corners]
            )
    return np.array(v), np.array(vt), polys


def canonical(tris):
    """Oriented triangles up to rotation of their corners, as a sorted list of tuples."""
    tris = np.asarray(tris)
    k = np.argmin(tris, axis=1)
    rolled = np.stack([tris[np.arange(len(tris)), (k + s) % 3] for s in range(3)], 1)
    return sorted(map(tuple, rolled.tolist()))


# ---- validation ------------------------------------------------------------------------------

TRI = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_mesh_stores_float32_and_int32():
    m = Mesh(TRI.tolist(), [[0, 1, 2], [0, 2, 3]])
    assert m.vertices.dtype == jnp.float32 and m.faces.dtype == jnp.int32
    assert m.normals is None and m.uvs is None
    assert (m.num_vertices, m.num_faces) == (4, 2)
    # Without x64 a float64 array is stored as float32 (JAX's default), int64 faces as int32.
    m64 = Mesh(TRI, np.array([[0, 1, 2]], np.int64), normals=TRI, uvs=TRI[:, :2])
    assert m64.vertices.dtype == m64.normals.dtype == m64.uvs.dtype == jnp.float32
    assert m64.faces.dtype == jnp.int32


@pytest.mark.x64
def test_mesh_keeps_float64_with_x64():
    m = Mesh(TRI, np.array([[0, 1, 2]], np.int64), normals=TRI, uvs=TRI[:, :2])
    assert m.vertices.dtype == m.normals.dtype == m.uvs.dtype == jnp.float64
    assert m.faces.dtype == jnp.int32
    assert Mesh(TRI.tolist(), [[0, 1, 2]]).vertices.dtype == jnp.float32  # lists stay float32
    assert mesh.icosphere(1, radius=np.float64(2.0)).vertices.dtype == jnp.float64
    assert mesh.icosphere(1).vertices.dtype == jnp.float32


def test_values_beyond_float32_are_refused_not_stored_as_inf():
    # Before: a finite float64 1e39 became inf in the float32 mesh (silently).
    big = TRI * np.array([1e39, 1, 1])
    with pytest.raises(ValueError, match=r"vertices must lie within float32's range.*row 1"):
        Mesh(big, [[0, 1, 2]])
    with pytest.raises(ValueError, match="normals must lie within float32's range"):
        Mesh(TRI, [[0, 1, 2]], normals=big)
    with pytest.raises(ValueError, match="vertices must lie within float32's range"):
        mesh.vertex_normals(big, [[0, 1, 2]])
    with pytest.raises(ValueError, match=r"radius \(a size, at most 1/4 of float32's largest"):
        mesh.icosphere(1, radius=1e39)
    with pytest.raises(ValueError, match="size"):
        mesh.box((1e39, 1.0, 1.0))


@pytest.mark.parametrize(
    "faces, message",
    [
        ([[0, 1, 2], [0, 2, 4]], r"faces\[1, 2\] = 4 \(1 of 6 indices"),
        ([[0, 1, 2], [-1, 2, 3]], r"faces\[1, 0\] = -1"),
        ([[0, 1, 2, 3]], r"triangles.*4 corners.*triangulate"),
        ([[0, 1, 2, 3], [0, 1, 2]], "triangulate"),  # ragged
        (np.zeros((0, 3), np.int32), "faces must not be empty"),
        ([], "faces must not be empty"),
        ([0, 1, 2], r"faces must have shape \[F, 3\]"),
    ],
)
def test_invalid_faces_raise_value_error(faces, message):
    with pytest.raises(ValueError, match=message):
        Mesh(TRI, faces)


def test_non_integer_faces_raise_type_error():
    with pytest.raises(TypeError, match="faces must hold integer vertex indices; got dtype float"):
        Mesh(TRI, [[0.0, 1.0, 2.0]])


@pytest.mark.parametrize(
    "vertices, message",
    [
        (np.zeros((0, 3)), "vertices must not be empty"),
        (np.zeros((4, 2)), r"vertices must have shape \[V, 3\]"),
        (np.where(np.arange(12).reshape(4, 3) % 5 == 4, np.nan, TRI), r"2 of 4 rows .* row 1\)"),
        (np.where(np.arange(12).reshape(4, 3) == 11, np.inf, TRI), r"1 of 4 rows .* row 3\)"),
    ],
)
def test_invalid_vertices_raise_value_error(vertices, message):
    with pytest.raises(ValueError, match=message):
        Mesh(vertices, [[0, 1, 2]])


def test_normals_and_uvs_need_one_row_per_vertex():
    with pytest.raises(ValueError, match=r"normals must have one row per vertex, shape \[4, 3\]"):
        Mesh(TRI, [[0, 1, 2]], normals=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"uvs must have shape \[4, 2\]"):
        Mesh(TRI, [[0, 1, 2]], uvs=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="uvs must be finite"):
        Mesh(TRI, [[0, 1, 2]], uvs=np.full((4, 2), np.nan))


def test_checks_are_skipped_under_jit_but_shapes_are_not():
    faces = np.array([[0, 1, 2]])
    fn = jax.jit(lambda v: Mesh(v, faces).with_normals().normals)
    assert np.all(np.isfinite(fn(jnp.asarray(TRI, jnp.float32))))
    with pytest.raises(ValueError, match="vertices must have shape"):
        jax.jit(lambda v: Mesh(v, faces))(jnp.zeros((4, 2)))


# ---- triangulate -----------------------------------------------------------------------------


def test_triangulate_fans_polygons_and_keeps_their_order():
    tris = mesh.triangulate([[0, 1, 2], [3, 4, 5, 6], [7, 8, 9, 10, 11]])
    assert tris.dtype == np.int32
    np.testing.assert_array_equal(
        tris, [[0, 1, 2], [3, 4, 5], [3, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    )
    quads = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    np.testing.assert_array_equal(
        mesh.triangulate(quads), [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    )
    # A quad made into a Mesh: both triangles face the same way as the quad.
    square = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    m = Mesh(square, mesh.triangulate([[0, 1, 2, 3]]))
    n = face_normals(*arrays(m))
    np.testing.assert_allclose(n / np.linalg.norm(n, axis=1, keepdims=True), [[0, 0, 1]] * 2)


@pytest.mark.parametrize(
    "polygons, error, message",
    [
        ([[0, 1]], ValueError, r"polygons\[0\] must be a sequence of at least 3"),
        ([[0, 1, 2], [1.5, 2, 3]], TypeError, r"polygons\[1\] must hold integer"),
        ([], ValueError, "must not be empty"),
    ],
)
def test_triangulate_rejects_bad_polygons(polygons, error, message):
    with pytest.raises(error, match=message):
        mesh.triangulate(polygons)


# ---- generators ------------------------------------------------------------------------------


@pytest.mark.parametrize("n_lat, n_lon", [(2, 3), (5, 7), (12, 24)])
def test_uv_sphere_is_closed_and_outward(n_lat, n_lon):
    m = mesh.uv_sphere(n_lat, n_lon, radius=1.5)
    v, f = arrays(m)
    assert len(v) == 2 + (n_lat - 1) * n_lon and len(f) == 2 * n_lon * (n_lat - 1)
    check_closed_and_oriented(f)
    assert euler_characteristic(f) == 2
    n = face_normals(v, f)
    centroids = v[f].mean(axis=1)
    assert np.einsum("ij,ij->", centroids, n) > 0
    assert np.all(np.einsum("ij,ij->i", centroids, n) > 0)  # convex about the origin: every face
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.5, rtol=1e-6)
    np.testing.assert_allclose(m.normals, v / 1.5, atol=1e-6)  # analytic normals


def test_uv_sphere_uvs_are_latlong_texture_coordinates():
    m = mesh.uv_sphere(6, 8)
    v = np.asarray(m.vertices, np.float64)
    uv = np.asarray(m.uvs)
    s, t, _ = LatLong(np.zeros((2, 4, 1))).to_texcoords(v)
    np.testing.assert_allclose(t, uv[:, 1], atol=1e-6)
    ring = np.abs(v[:, 1]) < 1 - 1e-6  # the poles have no azimuth
    du = (np.asarray(s)[ring] - uv[ring, 0] + 0.5) % 1 - 0.5
    np.testing.assert_allclose(du, 0, atol=1e-6)
    assert v[0, 1] == 1 and uv[0, 1] == 0  # t = 0 (row 0, the top of a texture) at +Y


def test_uv_sphere_with_seam_has_continuous_uvs_and_welds_closed():
    n_lat, n_lon = 6, 10
    m = mesh.uv_sphere(n_lat, n_lon, seam=True)
    v, f = arrays(m)
    uv = np.asarray(m.uvs, np.float64)[f]  # [F, 3, 2]
    span = uv.max(axis=1) - uv.min(axis=1)
    assert np.all(span[:, 0] <= 1 / n_lon + 1e-6) and np.all(span[:, 1] <= 1 / n_lat + 1e-6)
    assert uv[..., 0].max() == pytest.approx(1.0)
    with pytest.raises(AssertionError):
        check_closed_and_oriented(f)  # open by index along the seam
    pos, welded = weld(v, f)
    assert len(pos) == 2 + (n_lat - 1) * n_lon
    check_closed_and_oriented(welded)
    assert euler_characteristic(welded) == 2


@pytest.mark.parametrize(
    "make, levels",
    [(lambda k, r: mesh.uv_sphere(k, 2 * k, r), [4, 8, 16, 32]), (mesh.icosphere, [1, 2, 3, 4])],
)
def test_sphere_volumes_converge_to_four_thirds_pi_r_cubed(make, levels):
    r = 2.0
    exact = 4 / 3 * math.pi * r**3
    errors = []
    for k in levels:
        v, f = arrays(make(k, r))
        errors.append(exact - signed_volume(v, f))
    assert all(e > 0 for e in errors)  # inscribed polyhedra
    assert all(b < a / 3 for a, b in itertools.pairwise(errors))  # ~ 4x per step
    assert errors[-1] / exact < 0.01


@pytest.mark.parametrize("k", [0, 1, 3])
def test_icosphere_topology(k):
    m = mesh.icosphere(k, radius=0.5)
    v, f = arrays(m)
    assert (len(v), len(f)) == (10 * 4**k + 2, 20 * 4**k)
    check_closed_and_oriented(f)
    assert euler_characteristic(f) == 2
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.5, rtol=1e-6)
    assert np.all(np.einsum("ij,ij->i", v[f].mean(axis=1), face_normals(v, f)) > 0)
    np.testing.assert_allclose(m.normals, v / 0.5, atol=1e-6)
    assert m.uvs is None


def test_smooth_normals_approach_the_radial_direction():
    errors = []
    for n in (8, 16, 32):
        m = mesh.uv_sphere(n, 2 * n, radius=3.0)
        vn = np.asarray(mesh.vertex_normals(m.vertices, m.faces))
        np.testing.assert_allclose(np.linalg.norm(vn, axis=1), 1, atol=1e-6)
        errors.append(np.abs(vn - np.asarray(m.vertices) / 3).max())
    assert errors[1] < 0.6 * errors[0] and errors[2] < 0.6 * errors[1] and errors[2] < 0.02
    ico = mesh.icosphere(3)
    vn = mesh.vertex_normals(ico.vertices, ico.faces)
    np.testing.assert_allclose(vn, ico.vertices, atol=0.015)


def test_torus_is_closed_with_euler_characteristic_0_and_its_volume_converges():
    big, small = 2.0, 0.5
    exact = 2 * math.pi**2 * big * small**2
    errors = []
    for n in (8, 16, 32, 64):
        m = mesh.torus(big, small, 2 * n, n)
        v, f = arrays(m)
        assert (len(v), len(f)) == (2 * n * n, 4 * n * n)
        errors.append(exact - signed_volume(v, f))
    assert all(e > 0 for e in errors)
    assert all(b < a / 3 for a, b in itertools.pairwise(errors))
    assert errors[-1] / exact < 0.003
    check_closed_and_oriented(f)
    assert euler_characteristic(f) == 0
    # Outward: each face normal points away from the tube's core circle.
    c = v[f].mean(axis=1)
    core = big * c * [1, 0, 1] / np.linalg.norm(c[:, [0, 2]], axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", c - core, face_normals(v, f)) > 0)
    centre = big * v * [1, 0, 1] / np.linalg.norm(v[:, [0, 2]], axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(v - centre, axis=1), small, rtol=1e-6)
    with pytest.raises(ValueError, match="minor must be smaller than major"):
        mesh.torus(1.0, 1.0, 8, 8)


def test_box_volume_is_exact_and_normals_are_flat():
    m = mesh.box((1.0, 2.0, 3.0))
    v, f = arrays(m)
    assert (len(v), len(f)) == (24, 12)
    assert signed_volume(v, f) == 6.0
    n = face_normals(v, f)
    unit = n / np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(np.asarray(m.normals)[f], np.repeat(unit[:, None], 3, 1), atol=1e-7)
    np.testing.assert_allclose(np.abs(v), np.broadcast_to([0.5, 1.0, 1.5], v.shape))
    assert np.all(np.einsum("ij,ij->i", v[f].mean(axis=1), n) > 0)
    pos, welded = weld(v, f)
    assert len(pos) == 8
    check_closed_and_oriented(welded)
    assert euler_characteristic(welded) == 2
    uv = np.asarray(m.uvs)
    assert uv.min() == 0 and uv.max() == 1


def test_plane_area_orientation_and_uvs():
    size, n = (2.0, 3.0), (4, 5)
    m = mesh.plane(size, n)
    v, f = arrays(m)
    assert (len(v), len(f)) == (5 * 6, 2 * 4 * 5)
    fn = face_normals(v, f)
    assert np.sum(np.linalg.norm(fn, axis=1)) / 2 == pytest.approx(6.0, rel=1e-12)
    np.testing.assert_allclose(fn / np.linalg.norm(fn, axis=1, keepdims=True), [[0, 1, 0]] * len(f))
    np.testing.assert_array_equal(m.normals, np.broadcast_to([0, 1, 0], v.shape))
    assert np.all(v[:, 1] == 0)
    uv = np.asarray(m.uvs, np.float64)
    np.testing.assert_allclose(uv, np.stack([v[:, 0] / 2 + 0.5, v[:, 2] / 3 + 0.5], -1), atol=1e-7)
    assert np.all(v[uv[:, 1] == 0, 2] == -1.5)  # texture row 0 along the -z edge


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: mesh.uv_sphere(1, 8), "n_lat must be an integer >= 2"),
        (lambda: mesh.uv_sphere(4, 2), "n_lon must be an integer >= 3"),
        (lambda: mesh.uv_sphere(4, 8, radius=0.0), "radius"),
        (lambda: mesh.icosphere(-1), "subdivisions must be an integer >= 0"),
        (lambda: mesh.icosphere(1.0), "subdivisions must be an integer"),
        (lambda: mesh.box((1.0, 2.0)), "size must be 3 numbers"),
        (lambda: mesh.box((1.0, -2.0, 1.0)), "size"),
        (lambda: mesh.plane(n=(0, 1)), r"n\[0\] must be an integer >= 1"),
        (lambda: mesh.torus(2.0, 0.5, 2, 8), "n_major must be an integer >= 3"),
    ],
)
def test_generators_reject_invalid_arguments(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: mesh.icosphere(12), r"icosphere\(12\) \(167,772,162 vertices, 335,544,320"),
        (lambda: mesh.icosphere(40), r"icosphere\(40\)"),
        (lambda: mesh.uv_sphere(10**6, 10**6), r"uv_sphere\(1000000, 1000000\)"),
        (lambda: mesh.torus(2.0, 1.0, 10**6, 10**6), r"torus\(n_major=1000000"),
        (lambda: mesh.plane(n=(10**6, 10**6)), r"plane\(n=\(1000000, 1000000\)\)"),
    ],
)
def test_generators_refuse_meshes_too_large_for_memory(call, message):
    # Before: MemoryError or minutes of swapping half-way through.  The estimate is checked
    # before any array is allocated, so these return at once.
    from fresnelfit._validate import RequestTooLargeError

    with pytest.raises(RequestTooLargeError, match=message + ".*needs about"):
        call()


def test_generator_memory_estimate_follows_the_limit(monkeypatch):
    from fresnelfit._validate import RequestTooLargeError

    # About 64 B per triangle + 128 B per vertex (measured peaks: 98 to 133 B per triangle).
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(2**20))  # 1 MiB
    assert mesh.icosphere(2).num_faces == 320  # ~41 KB
    with pytest.raises(RequestTooLargeError, match=r"icosphere\(5\).*1\.0 MiB"):
        mesh.icosphere(5)  # 20,480 triangles: ~2.6 MB
    with pytest.raises(RequestTooLargeError, match="uv_sphere"):
        mesh.uv_sphere(64, 128)  # 16,128 triangles: ~2.1 MB
    assert mesh.box().num_faces == 12  # no size parameter: always small


# ---- vertex normals and their gradients --------------------------------------------------------


def test_vertex_normals_are_area_weighted():
    # Vertex 0 is shared by a large triangle in the xy plane and a small one in the xz plane.
    v = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 0.5], [0.5, 0, 0]])
    f = np.array([[0, 1, 2], [0, 3, 4]])
    n = np.asarray(mesh.vertex_normals(v, f))
    ref = np.array([0, 0, 4.0]) + np.cross(v[3], v[4])  # (0, 0, 4) + (0, 0.25, 0)
    np.testing.assert_allclose(n[0], ref / np.linalg.norm(ref), atol=1e-15)
    np.testing.assert_allclose(n[1], [0, 0, 1])
    assert mesh.vertex_normals(v.tolist(), f).dtype == jnp.float32


@pytest.mark.x64  # float64 vertices and float64 central differences (rel 1e-6)
def test_vertex_normal_gradients_are_finite_at_degenerate_triangles_and_isolated_vertices():
    v = jnp.array(
        [
            [0.0, 0, 0], [1, 0, 0], [0, 1, 0],  # a proper triangle
            [2.0, 0, 0], [3, 0, 0], [4, 0, 0],  # a collinear (zero-area) triangle
            [5.0, 5, 5],  # referenced by nothing
            [0.0, 0, 1],  # only in a triangle with a repeated index
        ],
        jnp.float64,
    )  # fmt: skip
    f = np.array([[0, 1, 2], [3, 4, 5], [7, 7, 0]])
    n = mesh.vertex_normals(v, f)
    np.testing.assert_array_equal(n[3:], 0)
    weights = jnp.asarray(np.random.default_rng(0).normal(size=v.shape))

    def loss(verts, normalize):
        return jnp.sum(normalize(verts) * weights)

    smooth = jax.jit(lambda x: loss(x, lambda y: mesh.vertex_normals(y, f)))
    grad = jax.jit(jax.grad(smooth))
    g = grad(v)
    assert np.all(np.isfinite(g))
    np.testing.assert_array_equal(g[6], 0)  # the isolated vertex does not move the loss
    assert np.any(g[:3] != 0)
    assert np.all(np.isfinite(grad(v.astype(jnp.float32))))

    def naive(x):  # what the double where avoids: 0/0 in the backward pass
        p = x[f]
        s = jnp.zeros_like(x)
        for k in range(3):
            s = s.at[f[:, k]].add(jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        return s / jnp.linalg.norm(s, axis=-1, keepdims=True)

    assert not np.all(np.isfinite(jax.jit(jax.grad(loss, 0), static_argnums=1)(v, naive)))
    # And the gradient is right where it is defined: central differences (float64).
    x = np.asarray(v) + np.random.default_rng(1).normal(scale=1e-3, size=v.shape)
    e = np.zeros_like(x)
    e[1, 2] = 1e-6
    fd = (smooth(x + e) - smooth(x - e)) / 2e-6
    assert grad(x)[1, 2] == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_with_normals_matches_vertex_normals_and_keeps_uvs():
    m = mesh.uv_sphere(4, 6)
    stripped = Mesh(m.vertices, m.faces, uvs=m.uvs)
    w = stripped.with_normals()
    np.testing.assert_array_equal(w.normals, mesh.vertex_normals(m.vertices, m.faces))
    np.testing.assert_array_equal(w.uvs, m.uvs)
    assert jax.jit(lambda x: x.with_normals())(stripped).normals.shape == (m.num_vertices, 3)


# ---- transform -------------------------------------------------------------------------------


def rotation(axis, angle):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def affine(a, b=(0.0, 0.0, 0.0)):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = a, b
    return m


def test_transform_moves_positions_and_normals():
    m = mesh.icosphere(1)
    r = rotation([1, 2, 3], 0.7)
    t = m.transform(affine(r, [1.0, -2.0, 0.5]))
    v0, f = arrays(m)
    np.testing.assert_allclose(t.vertices, v0 @ r.T + [1, -2, 0.5], atol=1e-6)
    np.testing.assert_allclose(t.normals, np.asarray(m.normals) @ r.T, atol=1e-6)
    np.testing.assert_array_equal(t.faces, f)
    assert signed_volume(*arrays(t)) == pytest.approx(signed_volume(v0, f), rel=1e-5)


def test_non_uniform_scale_gives_ellipsoid_normals():
    a, b, c = 2.0, 0.5, 1.0
    e = mesh.uv_sphere(6, 12).transform(np.diag([a, b, c, 1.0]))
    p = np.asarray(e.vertices, np.float64)
    ref = p / np.array([a, b, c]) ** 2  # gradient of x²/a² + y²/b² + z²/c²
    np.testing.assert_allclose(
        e.normals, ref / np.linalg.norm(ref, axis=1, keepdims=True), atol=1e-6
    )


def test_mirroring_keeps_triangles_counter_clockwise_outside():
    m = mesh.icosphere(1)
    v0, f0 = arrays(m)
    mirrored = m.transform(np.diag([-1.0, 1.0, 1.0, 1.0]))
    v, f = arrays(mirrored)
    np.testing.assert_array_equal(f, f0[:, [0, 2, 1]])
    assert signed_volume(v, f) == pytest.approx(signed_volume(v0, f0), rel=1e-6)
    assert np.all(np.einsum("ij,ij->i", v, np.asarray(mirrored.normals)) > 0)


def test_transform_is_differentiable_and_validates_its_matrix():
    m = mesh.box()

    def loss(mat):
        t = m.transform(mat)
        return jnp.sum(t.vertices**2) + jnp.sum(t.normals[:, 0])

    g = jax.jit(jax.grad(loss))(jnp.asarray(affine(rotation([0, 1, 0], 0.3), [1.0, 0, 0])))
    assert np.all(np.isfinite(g)) and np.any(g != 0)
    with pytest.raises(ValueError, match="matrix must be affine"):
        m.transform(np.diag([1.0, 1.0, 1.0, 2.0]))
    with pytest.raises(ValueError, match="invertible"):
        m.transform(np.diag([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="4x4"):
        m.transform(np.eye(3))


# ---- files -----------------------------------------------------------------------------------


def test_load_spot_keeps_uvs_and_welds_to_a_closed_genus_0_surface():
    spot = mesh.load(DATA / "spot_triangulated.obj")
    pos, vt, polys = parse_obj(DATA / "spot_triangulated.obj")
    assert (len(pos), len(vt), len(polys)) == (2930, 3225, 5856)
    # trimesh splits each position into one vertex per texture coordinate it carries (UV seams).
    assert spot.num_vertices == 3225 and spot.num_faces == 5856
    assert spot.vertices.dtype == jnp.float32 and spot.uvs is not None and spot.normals is None
    # Face k is the file's face k; corner by corner, its position and (u, 1 - v) match the file.
    corners = np.array(polys)  # [F, 3, 2]: (v, vt) per corner
    f = np.asarray(spot.faces)
    np.testing.assert_allclose(np.asarray(spot.vertices)[f], pos[corners[..., 0]], atol=1e-6)
    uv_file = vt[corners[..., 1]]
    np.testing.assert_allclose(np.asarray(spot.uvs)[f][..., 0], uv_file[..., 0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(spot.uvs)[f][..., 1], 1 - uv_file[..., 1], atol=1e-6)
    # Welded by position: the 2930 points, closed, consistently wound, genus 0, outward.
    p, welded = weld(*arrays(spot))
    assert len(p) == 2930
    check_closed_and_oriented(welded)
    assert euler_characteristic(welded) == 2  # genus 0
    assert signed_volume(p, welded) == pytest.approx(0.71826, rel=1e-4)


def test_load_teapot_triangulates_its_quads():
    pos, _, polys = parse_obj(DATA / "teapot.obj")
    sizes = np.bincount([len(p) for p in polys])
    assert (sizes[3], sizes[4], len(sizes)) == (48, 1104, 5)
    teapot = mesh.load(str(DATA / "teapot.obj"))
    assert teapot.num_vertices == 1350 and teapot.num_faces == 1104 * 2 + 48
    assert teapot.uvs is None
    np.testing.assert_allclose(teapot.vertices, pos, atol=1e-6)  # kept as written
    fans = mesh.triangulate([[c[0] for c in p] for p in polys])
    # The same oriented triangles as fanning each polygon (whatever diagonal order trimesh uses).
    assert canonical(np.asarray(teapot.faces)) == canonical(fans)


def test_load_round_trips_ply_and_glb_with_uvs(tmp_path):
    b = mesh.box((1.0, 2.0, 3.0))
    v, f = arrays(b)
    uv_trimesh = np.random.default_rng(2).uniform(size=(len(v), 2))  # v measured from the bottom
    tm = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv_trimesh), process=False)
    for ext in (".ply", ".glb"):
        path = tmp_path / f"box{ext}"
        tm.export(path)
        m = mesh.load(path)
        np.testing.assert_allclose(m.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(m.faces, f)
        expected = np.stack([uv_trimesh[:, 0], 1 - uv_trimesh[:, 1]], -1)
        np.testing.assert_allclose(m.uvs, expected, atol=1e-6)


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no mesh file"):
        mesh.load(tmp_path / "missing.obj")
    with pytest.raises(ValueError, match=r"unsupported extension '\.stl'.*\.obj, \.ply"):
        mesh.load(tmp_path / "model.stl")
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match="holds no triangles"):
        mesh.load(points)
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"\x00\x01 not a glb")
    with pytest.raises(ValueError, match="could not read mesh"):
        mesh.load(garbage)
