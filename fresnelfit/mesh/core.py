"""The :class:`Mesh` value, its checks, smooth normals, triangulation and file loading (the
conventions: :mod:`fresnelfit.mesh`)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .. import _programs
from .._numerics import float_dtype, safe_normalize
from .._validate import check_memory, check_range, is_traced

__all__ = [
    "LOAD_FORMATS",
    "Mesh",
    "load",
    "triangulate",
    "vertex_normals",
]

#: File extensions :func:`load` reads (through trimesh).
LOAD_FORMATS = (".obj", ".ply", ".gltf", ".glb")

_TRIANGULATE_HINT = (
    "triangulate polygons first with fresnelfit.mesh.triangulate(faces), or read files with "
    "fresnelfit.mesh.load(path), which triangulates"
)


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
        normals = safe_normalize(normals @ jnp.linalg.inv(a))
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
    return safe_normalize(acc)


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
    own, which opens them beside ``path`` (:func:`fresnelfit.io.dataset.read` passes one that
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
