r"""Triangle meshes: the :class:`Mesh` value, smooth normals, generators, file loading.

**Conventions.** The world is right-handed with +y up.  Faces are triangles of vertex indices
whose corners run **counter-clockwise seen from the front** (OpenGL's default front face,
``glFrontFace(GL_CCW)``); for a closed mesh the front is the outside, so the face normal
``(v1 - v0) x (v2 - v0)`` points outward.  Every generator here follows this, and
:meth:`Mesh.transform` keeps it under mirroring transforms.

Texture coordinates ``uvs`` are ``(s, t)`` in fresnelfit's image convention: ``t = 0`` is row 0 of
a texture image, the **top** row as image files show it, and ``s = 0`` its left column.  OBJ
files (and trimesh, which converts glTF to the OBJ convention) measure ``v`` from the bottom
instead, so :func:`load` stores ``t = 1 - v``.

Vertices are float32 (float64 only when given float64 arrays with ``jax_enable_x64`` on; files
and generators give float32), faces int32; values the stored dtype cannot hold (a float64
``1e39`` in a float32 mesh) are refused, not stored as inf.  Generators estimate their memory
before allocating and refuse a mesh that cannot fit (``icosphere(12)``: 335 million triangles)
with :class:`~fresnelfit._validate.RequestTooLargeError`, a ``ValueError``.  A :class:`Mesh` is
a pytree of arrays: it passes through ``jit`` and ``vmap``, and :func:`vertex_normals` and
:meth:`Mesh.transform` are differentiable in the vertex positions (and the matrix) with finite
gradients everywhere, degenerate triangles and unreferenced vertices included.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from . import _programs
from ._numerics import float_dtype, tiny
from ._validate import check_memory, check_range, is_traced

__all__ = [
    "LOAD_FORMATS",
    "Mesh",
    "box",
    "icosphere",
    "load",
    "plane",
    "torus",
    "triangulate",
    "uv_sphere",
    "vertex_normals",
]

#: File extensions :func:`load` reads (through trimesh).
LOAD_FORMATS = (".obj", ".ply", ".gltf", ".glb")

_TRIANGULATE_HINT = (
    "triangulate polygons first with fresnelfit.mesh.triangulate(faces), or read files with "
    "fresnelfit.mesh.load(path), which triangulates"
)


def _safe_normalize(v: jax.Array) -> jax.Array:
    """``v / |v|`` along the last axis, 0 where ``v = 0``, with finite gradients (double where)."""
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > tiny(v.dtype)
    return jnp.where(ok, v * jax.lax.rsqrt(jnp.where(ok, n2, jnp.ones_like(n2))), 0)


# ---- validation ------------------------------------------------------------------------------


def _as_array(x):
    return x if hasattr(x, "shape") and hasattr(x, "dtype") else np.asarray(x)


def _check_points(x, name: str, width: int, count: int | None = None, dtype=None):
    """A real ``[N, width]`` array (``N == count`` if given, else ``N >= 1``), checked finite
    (and, with ``dtype``, representable in it: a float64 value beyond float32's range would
    become inf when stored as float32)."""
    x = _as_array(x)
    dt = np.dtype(x.dtype)
    if dt == np.bool_ or not (np.issubdtype(dt, np.floating) or np.issubdtype(dt, np.integer)):
        raise TypeError(f"{name} must hold real numbers; got dtype {dt}")
    n = "V" if count is None else str(count)
    if x.ndim != 2 or x.shape[1] != width:
        raise ValueError(f"{name} must have shape [{n}, {width}]; got {list(x.shape)}")
    if count is None and x.shape[0] == 0:
        raise ValueError(f"{name} must not be empty; got shape {list(x.shape)}")
    if count is not None and x.shape[0] != count:
        raise ValueError(
            f"{name} must have one row per vertex, shape [{count}, {width}]; got {list(x.shape)}"
        )
    if not is_traced(x):
        a = np.asarray(x, np.float64)
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            raise ValueError(
                f"{name} must be finite; {int(bad.sum())} of {len(bad)} rows hold NaN or Inf "
                f"(first: row {int(np.argmax(bad))})"
            )
        if dtype is not None:
            big = float(np.finfo(dtype).max)
            bad = ~np.all(np.abs(a) <= big, axis=1)
            if bad.any():
                raise ValueError(
                    f"{name} must lie within {np.dtype(dtype).name}'s range (+-{big:.3g}), the "
                    f"dtype they are stored in; {int(bad.sum())} of {len(bad)} rows do not "
                    f"(first: row {int(np.argmax(bad))}); rescale them or enable jax_enable_x64"
                )
    return x


def _check_faces(faces, num_vertices: int):
    """Integer ``[F, 3]`` faces with ``F >= 1`` and indices in ``[0, num_vertices)``."""
    if not (hasattr(faces, "shape") and hasattr(faces, "dtype")):
        try:
            faces = np.asarray(faces)
        except ValueError:  # ragged: polygons of different sizes
            faces = None
        if faces is None or faces.dtype == object:
            raise ValueError(
                f"faces must be a rectangular [F, 3] array of triangles; {_TRIANGULATE_HINT}"
            )
    if faces.size == 0:  # before the dtype: np.asarray([]) is float64
        raise ValueError(f"faces must not be empty; got shape {list(faces.shape)}")
    dt = np.dtype(faces.dtype)
    if dt == np.bool_ or not np.issubdtype(dt, np.integer):
        raise TypeError(f"faces must hold integer vertex indices; got dtype {dt}")
    if faces.ndim != 2 or faces.shape[1] < 3:
        raise ValueError(f"faces must have shape [F, 3]; got {list(faces.shape)}")
    if faces.shape[1] != 3:
        raise ValueError(
            f"faces must be triangles, shape [F, 3]; got polygons with {faces.shape[1]} corners "
            f"(shape {list(faces.shape)}): {_TRIANGULATE_HINT}"
        )
    if not is_traced(faces):
        f = np.asarray(faces)
        bad = (f < 0) | (f >= num_vertices)
        if bad.any():
            i, k = (int(a) for a in np.argwhere(bad)[0])
            raise ValueError(
                f"faces must index the {num_vertices} vertices, in [0, {num_vertices - 1}]; "
                f"got faces[{i}, {k}] = {int(f[i, k])} ({int(bad.sum())} of {f.size} indices "
                f"out of range)"
            )
    return faces


def _check_int(x, name: str, lo: int) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < lo:
        raise ValueError(f"{name} must be an integer >= {lo}; got {x!r}")
    return int(x)


def _check_positive(x, name: str, size: int | None = None) -> np.ndarray:
    """Concrete positive number(s); ``size`` values for a tuple argument."""
    if is_traced(x):
        raise TypeError(
            f"{name} must be a concrete number (generators build meshes in NumPy); scale the "
            f"mesh with Mesh.transform for a differentiable size"
        )
    a = np.asarray(x)
    want = () if size is None else (size,)
    if a.shape != want:
        what = "a number" if size is None else f"{size} numbers"
        raise ValueError(f"{name} must be {what}; got {x!r}")
    # At most 1/4 of the largest value of the dtype the mesh is stored in (float32 unless x64
    # and a float64 argument), so that no vertex position overflows to inf.
    dtype = float_dtype(x)
    meaning = f"a size, at most 1/4 of {np.dtype(dtype).name}'s largest value"
    check_range(a, name, lo=0.0, lo_open=True, hi=float(np.finfo(dtype).max) / 4, meaning=meaning)
    return a.astype(np.float64)


# Peak memory of a generator (NumPy float64 / int64 working arrays, then the Mesh's checks and
# its JAX arrays), measured with VmHWM for 1 to 2 million triangles: 98 to 133 bytes per
# triangle with about two triangles per vertex.
_BYTES_PER_FACE, _BYTES_PER_VERTEX = 64, 128


def _check_size(what: str, n_vertices: int, n_faces: int, hint: str) -> None:
    """Refuse a generator call whose mesh cannot fit in memory, before building it."""
    check_memory(
        _BYTES_PER_FACE * n_faces + _BYTES_PER_VERTEX * n_vertices,
        f"{what} ({n_vertices:,} vertices, {n_faces:,} triangles)",
        hint=hint,
    )


# ---- the mesh --------------------------------------------------------------------------------


class Mesh(eqx.Module):
    """A triangle mesh.

    **Fields:** ``vertices`` ``[V, 3]`` positions; ``faces`` ``[F, 3]`` int32 vertex indices,
    counter-clockwise seen from the front (the outside of a closed mesh); ``normals``
    ``[V, 3]`` unit vertex normals or ``None``; ``uvs`` ``[V, 2]`` texture coordinates
    ``(s, t)``, ``t = 0`` at the top row of the texture image, or ``None``.

    **Raises** (concrete arrays): ``TypeError`` for non-real vertices or non-integer faces;
    ``ValueError`` for wrong shapes, no vertices or no faces, NaN or Inf (naming how many rows
    and the first), a face index outside ``[0, V)`` (naming the first), or faces that are not
    triangles (``[F, 4]`` quads, ragged polygon lists: use :func:`triangulate` or
    :func:`load`).  Degenerate triangles and unreferenced vertices are allowed.  Under a
    transformation only shapes are checked.
    """

    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    normals: Float[Array, "V 3"] | None
    uvs: Float[Array, "V 2"] | None

    def __init__(
        self,
        vertices: Float[ArrayLike, "V 3"],
        faces: Int[ArrayLike, "F 3"],
        normals: Float[ArrayLike, "V 3"] | None = None,
        uvs: Float[ArrayLike, "V 2"] | None = None,
    ):
        dtype = float_dtype(vertices)  # of the argument: a list of floats stays float32
        vertices = _check_points(vertices, "vertices", 3, dtype=dtype)
        v = vertices.shape[0]
        faces = _check_faces(faces, v)
        self.vertices = jnp.asarray(vertices, dtype=dtype)
        self.faces = jnp.asarray(faces, dtype=jnp.int32)
        self.normals = (
            None
            if normals is None
            else jnp.asarray(_check_points(normals, "normals", 3, v, dtype), dtype=dtype)
        )
        self.uvs = (
            None if uvs is None else jnp.asarray(_check_points(uvs, "uvs", 2, v, dtype), dtype)
        )

    @property
    def num_vertices(self) -> int:
        """``V``, the number of vertices."""
        return self.vertices.shape[0]

    @property
    def num_faces(self) -> int:
        """``F``, the number of triangles."""
        return self.faces.shape[0]

    def with_normals(self) -> Mesh:
        """A copy with ``normals`` set to :func:`vertex_normals` of its vertices and faces."""
        return Mesh(self.vertices, self.faces, vertex_normals(self.vertices, self.faces), self.uvs)

    def transform(self, matrix: Float[ArrayLike, "4 4"]) -> Mesh:
        """The mesh moved by an affine ``[4, 4]`` matrix (column vectors: ``p' = M p``).

        Positions become ``A p + b`` (``A = M[:3, :3]``, ``b = M[:3, 3]``); normals become
        ``normalize(A^-T n)``, which keeps them perpendicular to the surface under non-uniform
        scaling.  A mirroring matrix (``det A < 0``) would turn counter-clockwise triangles
        clockwise, so their winding is reversed (corners 1 and 2 swapped) to keep the front
        faces outside; ``uvs`` are kept.  Differentiable in the matrix and the vertices.

        **Raises** ``ValueError`` (concrete matrix) if the shape is not ``[4, 4]``, an entry is
        not finite, the last row is not ``(0, 0, 0, 1)`` (a projection: use
        :meth:`fresnelfit.camera.Camera.project`) or ``A`` is singular.
        """
        m = _as_array(matrix)
        if tuple(m.shape) != (4, 4):
            raise ValueError(f"matrix must be a 4x4 matrix; got shape {list(m.shape)}")
        check_range(m, "matrix")
        if not is_traced(m):
            a = np.asarray(m, np.float64)
            if not np.array_equal(a[3], [0.0, 0.0, 0.0, 1.0]):
                raise ValueError(
                    f"matrix must be affine, with last row (0, 0, 0, 1); got {a[3].tolist()}"
                )
            if np.linalg.cond(a[:3, :3]) > 1e12:
                raise ValueError("matrix must be invertible; its 3x3 part is singular")
        dtype = float_dtype(self.vertices, matrix)
        vertices, faces, normals = _transform(
            jnp.asarray(m, dtype),
            self.vertices.astype(dtype),
            self.faces,
            None if self.normals is None else self.normals.astype(dtype),
        )
        return Mesh(vertices, faces, normals, self.uvs)


@_programs.jit
def _transform(m, vertices, faces, normals):
    a, b = m[:3, :3], m[:3, 3]
    if normals is not None:
        # (A^-T n) for row vectors n: n @ A^-1.
        normals = _safe_normalize(normals @ jnp.linalg.inv(a))
    faces = jnp.where(jnp.linalg.det(a) < 0, faces[:, jnp.array([0, 2, 1])], faces)
    return vertices @ a.T + b, faces, normals


def vertex_normals(
    vertices: Float[ArrayLike, "V 3"], faces: Int[ArrayLike, "F 3"]
) -> Float[Array, "V 3"]:
    """Smooth unit vertex normals, area-weighted.

    Each vertex gets the sum of the unnormalized normals ``(v1 - v0) x (v2 - v0)`` (twice the
    area times the unit normal) of the triangles around it, normalized.  A vertex whose sum is
    zero (unreferenced, or only in degenerate triangles) gets the zero vector, and the
    normalization is written so that the gradient is finite there too (double where).
    Counter-clockwise faces give outward normals.  Differentiable in ``vertices``.
    """
    dtype = float_dtype(vertices)
    vertices = _check_points(vertices, "vertices", 3, dtype=dtype)
    faces = jnp.asarray(_check_faces(faces, vertices.shape[0]), jnp.int32)
    return _vertex_normals(jnp.asarray(vertices, dtype), faces)


@_programs.jit
def _vertex_normals(v: jax.Array, faces: jax.Array) -> jax.Array:
    # One compiled kernel per shape (eagerly, op-by-op dispatch costs more than the maths).
    p0, p1, p2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    n = jnp.cross(p1 - p0, p2 - p0)
    acc = jnp.zeros_like(v)
    for k in range(3):
        acc = acc.at[faces[:, k]].add(n)
    return _safe_normalize(acc)


def triangulate(polygons: Sequence[Sequence[int]] | Int[ArrayLike, "F K"]) -> np.ndarray:
    """Fan-triangulate polygons: ``[p0, p1, ..., pk]`` -> ``(p0, p1, p2), (p0, p2, p3), ...``.

    **Arguments:** ``polygons``, a list of polygons of any sizes (each a sequence of at least
    3 vertex indices, in order around the polygon), or a rectangular ``[F, K]`` integer array.
    The corner order, and so the front side, is kept.  A fan is right for convex polygons (and
    any polygon star-shaped about its first corner); it is not a general polygon triangulator.

    **Returns** an int32 NumPy array ``[T, 3]``: ``K - 2`` triangles per polygon, in the order
    of the polygons.  Triangles pass through unchanged.
    """
    if hasattr(polygons, "shape") and getattr(polygons, "ndim", 0) == 2:
        polygons = np.asarray(polygons)
        rows = [polygons[i] for i in range(polygons.shape[0])]
    else:
        rows = list(polygons)
    tris = []
    for i, p in enumerate(rows):
        a = np.asarray(p)
        if a.ndim != 1 or a.shape[0] < 3:
            raise ValueError(
                f"polygons[{i}] must be a sequence of at least 3 vertex indices; got {p!r}"
            )
        if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
            raise TypeError(f"polygons[{i}] must hold integer vertex indices; got {p!r}")
        k = a.shape[0]
        tris.append(np.stack([np.full(k - 2, a[0]), a[1:-1], a[2:]], axis=1))
    if not tris:
        raise ValueError("polygons must not be empty")
    return np.concatenate(tris).astype(np.int32)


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


# ---- files -----------------------------------------------------------------------------------


def load(path: str | os.PathLike, *, process: bool = False, resolver=None) -> Mesh:
    """Read a triangle mesh from an OBJ, PLY, glTF or GLB file (through trimesh).

    Calls ``trimesh.load(path, force="mesh", process=process)``: a file with several meshes
    (a glTF scene) is concatenated into one.  Polygons are triangulated by trimesh (a quad
    ``a b c d`` becomes ``(a, b, c)`` and ``(c, d, a)``, larger polygons fans), keeping their
    corner order.  UVs are kept when the file has them (``mesh.visual.uv`` of a
    ``TextureVisuals``), converted to fresnelfit's ``t = 0`` at the top: ``(s, t) = (u, 1 - v)``.
    Normals stored in the file are not read: call :meth:`Mesh.with_normals`.  Vertices come back
    as float32.

    With ``process=False`` (default) vertices are kept as written, except that trimesh splits a
    vertex that has different texture coordinates in different faces (at UV seams) so that each
    vertex carries one uv; the mesh is then not closed by index even if the surface is.
    ``process=True`` lets trimesh merge duplicate vertices (never across different uvs) and
    drop degenerate faces.  ``resolver``: the ``trimesh.resolvers.Resolver`` that opens the
    files the mesh names (an OBJ's ``mtllib`` and textures, glTF buffers); by default trimesh's
    own, which opens them beside ``path`` (:func:`fresnelfit.dataset.read` passes one that
    keeps them inside the dataset).

    **Raises** ``FileNotFoundError`` for a missing file, ``ValueError`` for an unsupported
    extension (see :data:`LOAD_FORMATS`), a file trimesh cannot read, or one with no triangles.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in LOAD_FORMATS:
        raise ValueError(
            f"cannot load {path!r}: unsupported extension {ext or '(none)'!r}; "
            f"supported: {', '.join(LOAD_FORMATS)}"
        )
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no mesh file at {path!r}")
    import trimesh  # deferred: importing it costs about half a second

    try:
        kwargs = {} if resolver is None else {"resolver": resolver}
        tm = trimesh.load(path, force="mesh", process=process, **kwargs)
    except Exception as err:  # trimesh raises many kinds for malformed files
        raise ValueError(f"could not read mesh {path!r}: {type(err).__name__}: {err}") from err
    if not isinstance(tm, trimesh.Trimesh) or len(tm.vertices) == 0 or len(tm.faces) == 0:
        raise ValueError(f"mesh file {path!r} holds no triangles")
    vertices = np.asarray(tm.vertices, np.float32)
    uvs = None
    visual = tm.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        uv = np.asarray(visual.uv, np.float64)
        if uv.ndim == 2 and uv.shape[0] == len(vertices) and uv.shape[1] >= 2:
            uvs = np.stack([uv[:, 0], 1 - uv[:, 1]], -1).astype(np.float32)
    return Mesh(vertices, np.asarray(tm.faces, np.int64), None, uvs)
