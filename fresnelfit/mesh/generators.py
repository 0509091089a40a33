"""Mesh generators: a UV sphere, an icosphere, a torus, a box and a plane, each counter-clockwise
seen from outside (:mod:`fresnelfit.mesh`'s conventions), each estimating its memory first."""

from __future__ import annotations

import math

import numpy as np

from .._numerics import float_dtype
from .core import Mesh, _check_int, _check_positive, _check_size

# ---- generators ------------------------------------------------------------------------------


def _grid_quads(a, b, c, d) -> np.ndarray:
    """Two triangles ``(a, b, c)`` and ``(a, c, d)`` per quad ``a b c d`` (index arrays)."""
    return np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)


def uv_sphere(n_lat: int, n_lon: int, radius=1.0, *, seam: bool = False) -> Mesh:
    """A latitude-longitude sphere about the origin with analytic normals and uvs.

    ``n_lat >= 2`` latitude bands from the north pole (+y) to the south pole and ``n_lon >= 3``
    longitude segments.  A vertex at colatitude ``theta = pi r / n_lat`` and longitude
    ``phi = 2 pi j / n_lon`` sits at ``radius (sin theta sin phi, cos theta, -sin theta cos
    phi)``, its normal is that direction, and its uv is ``(j / n_lon, r / n_lat)``: exactly the
    texture coordinates :class:`fresnelfit.envmap.LatLong` gives that direction (``u = 0`` at -Z,
    1/4 at +X; ``t = 0`` at +Y), so a lat-long image textures the sphere as the environment it
    holds (which reads mirrored from outside, as a sky globe does).

    With ``seam=False`` (default) the mesh is closed: each pole is one vertex and the
    longitude ``u = 0`` column is shared, so every edge has two triangles and the Euler
    characteristic is 2; ``2 + (n_lat - 1) n_lon`` vertices, ``2 n_lon (n_lat - 1)`` triangles.
    Per-vertex uvs cannot be continuous on a closed sphere: the last column of triangles
    interpolates ``u`` from ``(n_lon - 1) / n_lon`` back to 0, and the pole vertices have
    ``u = 1/2``.  With ``seam=True`` the ``u = 0`` column is duplicated at ``u = 1`` and each
    pole is split into one vertex per segment at ``u = (j + 1/2) / n_lon``, so the uvs are
    continuous over every triangle (texture-ready) and the mesh is closed only once vertices at
    equal positions are welded.  Triangles are counter-clockwise seen from outside.
    """
    n_lat, n_lon = _check_int(n_lat, "n_lat", 2), _check_int(n_lon, "n_lon", 3)
    r_ = _check_positive(radius, "radius")
    _check_size(
        f"uv_sphere({n_lat}, {n_lon})",
        (n_lat + 1) * (n_lon + 1),
        2 * n_lon * (n_lat - 1),
        "use fewer latitude bands or longitude segments",
    )
    dtype = float_dtype(radius)
    rings = np.arange(1, n_lat)
    cols = np.arange(n_lon + 1 if seam else n_lon)
    theta = math.pi * rings[:, None] / n_lat
    phi = 2 * math.pi * cols[None, :] / n_lon
    theta, phi = np.broadcast_arrays(theta, phi)
    if seam:
        pole_u = (np.arange(n_lon) + 0.5) / n_lon
    else:
        pole_u = np.array([0.5])
    npole = len(pole_u)
    ring_dirs = np.stack(
        [np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1
    ).reshape(-1, 3)
    ring_uv = np.stack([phi / (2 * math.pi), theta / math.pi], -1).reshape(-1, 2)
    dirs = np.concatenate(
        [np.tile([0.0, 1.0, 0.0], (npole, 1)), ring_dirs, np.tile([0.0, -1.0, 0.0], (npole, 1))]
    )
    uv = np.concatenate(
        [
            np.stack([pole_u, np.zeros(npole)], -1),
            ring_uv,
            np.stack([pole_u, np.ones(npole)], -1),
        ]
    )
    width = len(cols)
    south0 = npole + (n_lat - 1) * width

    def ring(r, j):  # vertex index of ring r (1-based) and column j
        return npole + (r - 1) * width + (j if seam else j % n_lon)

    j = np.arange(n_lon)
    north = j if seam else np.zeros(n_lon, int)
    south = south0 + (j if seam else np.zeros(n_lon, int))
    tris = [np.stack([north, ring(1, j + 1), ring(1, j)], -1)]
    r, jj = np.meshgrid(np.arange(1, n_lat - 1), j, indexing="ij")
    tris.append(_grid_quads(ring(r, jj), ring(r, jj + 1), ring(r + 1, jj + 1), ring(r + 1, jj)))
    tris.append(np.stack([ring(n_lat - 1, j), ring(n_lat - 1, j + 1), south], -1))
    faces = np.concatenate(tris).astype(np.int32)
    return Mesh((r_ * dirs).astype(dtype), faces, dirs.astype(dtype), uv.astype(dtype))


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    g = (1 + math.sqrt(5)) / 2
    v = np.array(
        [
            [-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0],
            [0, -1, g], [0, 1, g], [0, -1, -g], [0, 1, -g],
            [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ]
    )  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    # Orient every face outward (counter-clockwise seen from outside) whatever the table says.
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    inward = np.einsum("ij,ij->i", n, v[f].sum(axis=1)) < 0
    f[inward] = f[inward][:, [0, 2, 1]]
    return v, f


def _subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split each triangle in 4 at its (shared) edge midpoints, pushed out to the sphere."""
    nf = len(f)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    unique, inverse = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)
    mid = v[unique[:, 0]] + v[unique[:, 1]]
    mid /= np.linalg.norm(mid, axis=1, keepdims=True)
    ab, bc, ca = inverse.reshape(3, nf) + len(v)
    a, b, c = f.T
    faces = np.concatenate(
        [np.stack(t, -1) for t in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))]
    )
    return np.concatenate([v, mid]), faces


def icosphere(subdivisions: int, radius=1.0) -> Mesh:
    """A geodesic sphere about the origin: an icosahedron with each triangle split ``4^k`` ways.

    ``subdivisions = k >= 0``; ``10 4^k + 2`` vertices (all on the sphere) and ``20 4^k``
    triangles, closed, counter-clockwise seen from outside, normals = unit positions.  No uvs
    (a closed mesh has no continuous per-vertex uvs; see :func:`uv_sphere`).
    """
    k = _check_int(subdivisions, "subdivisions", 0)
    r = _check_positive(radius, "radius")
    _check_size(f"icosphere({k})", 10 * 4**k + 2, 20 * 4**k, "use fewer subdivisions")
    v, f = _icosahedron()
    for _ in range(k):
        v, f = _subdivide(v, f)
    dtype = float_dtype(radius)
    return Mesh((r * v).astype(dtype), f.astype(np.int32), v.astype(dtype))


def torus(major, minor, n_major: int, n_minor: int) -> Mesh:
    """A ring torus about the y axis: tube radius ``minor`` around a circle of radius ``major``.

    ``major > minor > 0``; ``n_major >= 3`` segments around the y axis and ``n_minor >= 3``
    around the tube.  The vertex at ring angle ``phi = 2 pi i / n_major`` and tube angle
    ``theta = 2 pi j / n_minor`` is at ``((R + r cos theta) cos phi, r sin theta,
    (R + r cos theta) sin phi)`` with normal ``(cos theta cos phi, sin theta, cos theta sin
    phi)``.  Closed (Euler characteristic 0), counter-clockwise seen from outside;
    ``n_major n_minor`` vertices, ``2 n_major n_minor`` triangles, no uvs.
    """
    big, small = _check_positive(major, "major"), _check_positive(minor, "minor")
    if not small < big:
        raise ValueError(
            f"minor must be smaller than major (a ring torus); got {minor!r} >= {major!r}"
        )
    n_major, n_minor = _check_int(n_major, "n_major", 3), _check_int(n_minor, "n_minor", 3)
    _check_size(
        f"torus(n_major={n_major}, n_minor={n_minor})",
        n_major * n_minor,
        2 * n_major * n_minor,
        "use fewer segments",
    )
    phi = 2 * math.pi * np.arange(n_major)[:, None] / n_major
    theta = 2 * math.pi * np.arange(n_minor)[None, :] / n_minor
    normal = np.stack(
        np.broadcast_arrays(
            np.cos(theta) * np.cos(phi), np.sin(theta), np.cos(theta) * np.sin(phi)
        ),
        -1,
    ).reshape(-1, 3)
    ring = np.stack(np.broadcast_arrays(np.cos(phi), 0 * theta, np.sin(phi)), -1).reshape(-1, 3)
    pos = big * ring + small * normal
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")

    def idx(i, j):
        return (i % n_major) * n_minor + j % n_minor

    faces = _grid_quads(idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j))
    dtype = float_dtype(major, minor)
    return Mesh(pos.astype(dtype), faces.astype(np.int32), normal.astype(dtype))


#: Each box face: (outward normal axis and sign, right axis a, up axis b) with a x b = normal.
_BOX_FACES = (
    ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    ((-1, 0, 0), (0, 0, 1), (0, 1, 0)),
    ((0, 1, 0), (1, 0, 0), (0, 0, -1)),
    ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    ((0, 0, -1), (-1, 0, 0), (0, 1, 0)),
)


def box(size=(1.0, 1.0, 1.0)) -> Mesh:
    """An axis-aligned box centred on the origin, ``size = (x, y, z)`` edge lengths.

    24 vertices (4 per face, so each face has its own flat normal and uvs) and 12 triangles,
    counter-clockwise seen from outside.  Faces in the order +X, -X, +Y, -Y, +Z, -Z; each face's
    uvs span the unit square (``t = 0`` along its upper edge as seen from outside, with +y up
    for the side faces and -z up for the top).  Closed once equal positions are welded.
    """
    half = _check_positive(size, "size", 3) / 2
    dtype = float_dtype(size)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)  # (along a, along b)
    pos, nrm, uv, faces = [], [], [], []
    for k, (n, a, b) in enumerate(_BOX_FACES):
        n, a, b = (np.array(x, np.float64) for x in (n, a, b))
        pos.append((n + corners[:, :1] * a + corners[:, 1:] * b) * half)
        nrm.append(np.tile(n, (4, 1)))
        uv.append(np.stack([(1 + corners[:, 0]) / 2, (1 - corners[:, 1]) / 2], -1))
        faces += [[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
    return Mesh(
        np.concatenate(pos).astype(dtype),
        np.array(faces, np.int32),
        np.concatenate(nrm).astype(dtype),
        np.concatenate(uv).astype(dtype),
    )


def plane(size=(1.0, 1.0), n=(1, 1)) -> Mesh:
    """A flat grid in the xz plane (y = 0) centred on the origin, facing +y.

    ``size = (x, z)`` extents; ``n = (n_x, n_z)`` cells along x and z, 2 triangles each,
    counter-clockwise seen from above (+y).  ``(n_x + 1) (n_z + 1)`` vertices, normals +y;
    the vertex at ``(x, 0, z)`` has uv ``(x / size_x + 1/2, z / size_z + 1/2)``, so row 0 of a
    texture lies along the -z edge (the far edge for the default camera looking down -Z).
    """
    sx, sz = _check_positive(size, "size", 2)
    if not (isinstance(n, tuple | list) and len(n) == 2):
        raise ValueError(f"n must be (n_x, n_z), two integers >= 1; got {n!r}")
    nx, nz = _check_int(n[0], "n[0]", 1), _check_int(n[1], "n[1]", 1)
    _check_size(f"plane(n=({nx}, {nz}))", (nx + 1) * (nz + 1), 2 * nx * nz, "use fewer cells")
    s = np.arange(nx + 1) / nx
    t = np.arange(nz + 1) / nz
    ss, tt = np.meshgrid(s, t)  # [nz + 1, nx + 1]: row i along z, column j along x
    pos = np.stack([(ss - 0.5) * sx, np.zeros_like(ss), (tt - 0.5) * sz], -1).reshape(-1, 3)
    uv = np.stack([ss, tt], -1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(nz), np.arange(nx), indexing="ij")

    def idx(i, j):
        return i * (nx + 1) + j

    # +z then +x is clockwise from above; (i, j) -> (i + 1, j) -> (i + 1, j + 1) is CCW.
    faces = _grid_quads(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1))
    dtype = float_dtype(size)
    normals = np.tile([0.0, 1.0, 0.0], (len(pos), 1))
    return Mesh(pos.astype(dtype), faces.astype(np.int32), normals.astype(dtype), uv.astype(dtype))
