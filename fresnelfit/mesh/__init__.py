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

from .core import LOAD_FORMATS as LOAD_FORMATS
from .core import Mesh as Mesh
from .core import load as load
from .core import triangulate as triangulate
from .core import vertex_normals as vertex_normals
from .generators import box as box
from .generators import icosphere as icosphere
from .generators import plane as plane
from .generators import torus as torus
from .generators import uv_sphere as uv_sphere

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
