r"""Cameras: OpenGL view and projection matrices, and the image convention of fresnelfit.

**Conventions.** The world is right-handed with +y up.  Cameras are OpenGL's: in eye space the
camera sits at the origin and looks down -Z with +Y up and +X to the right; a projection maps eye
space to clip space, the homogeneous divide gives normalized device coordinates (NDC) in
[-1, 1]^3, and window depth is ``(z_ndc + 1) / 2`` in [0, 1] (``glDepthRange(0, 1)``), so the near
plane has depth 0 and the far plane depth 1.  Matrices act on column vectors,
``clip = projection @ view @ (x, y, z, 1)``, and are stored row-major as ``[4, 4]`` arrays (the
transpose of what ``glLoadMatrixf`` reads).

**Image convention (rows from the top).** An image of resolution ``(H, W)`` is an array
``[H, W, ...]`` whose **row 0 is the top of the image (NDC y = +1)** and whose column 0 is at the
left (NDC x = -1): pixel ``(i, j)`` has its centre at

    x_ndc = -1 + (2 j + 1) / W,        y_ndc = 1 - (2 i + 1) / H.

This is the order in which image files and viewers show rows, and it is the image convention of
fresnelfit's rasterizer.  OpenGL's window coordinates count rows from the *bottom*; an image read
back with ``glReadPixels`` must be flipped vertically to compare with it.

**Pixel coordinates** are continuous screen coordinates ``(x, y)`` in pixels, ``x`` along the
columns and ``y`` down the rows (the rasterizer's screen space): pixel ``(i, j)`` covers
``x in [j, j + 1)``, ``y in [i, i + 1)`` and has its centre at ``(x, y) = (j + 1/2, i + 1/2)``,
so ``x = (x_ndc + 1) W / 2`` and ``y = (1 - y_ndc) H / 2``.  They are GL's window coordinates
with the y axis flipped (``y = H - y_window``).  Note the order: ``(x, y)`` is
``(column, row)``, the reverse of the array index ``[i, j]``.  See :func:`ndc_to_pixel` and
:func:`pixel_to_ndc`.

**Precision and checks.** Every function computes in float32 unless given float64 arrays with
``jax_enable_x64`` on (Python scalars never promote).  Invalid concrete arguments raise
``ValueError``/``TypeError`` naming the argument: wrong shapes, non-real or non-finite values,
values the dtype computed in cannot hold (a float64 ``1e39`` would become inf in float32, a
positive ``1e-50`` zero), and degenerate cameras, judged on the values computed with (``eye``
and ``target`` distinct in float64 but equal in float32 are refused);
:meth:`Camera.ray_directions` refuses an image too large for the machine's memory
(:class:`~fresnelfit._validate.RequestTooLargeError`).  Under ``jit``/``vmap``/``grad`` values
cannot be checked (shapes still are), and degenerate inputs then give zero rows or non-finite
matrices as each function documents.  Every function is differentiable in its floating
arguments.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import _programs
from ._numerics import as_float, float_dtype, safe_normalize
from ._validate import check_memory, check_range, check_resolution, is_traced
from .envmap._sampling import CUBE_MA, CUBE_SC, CUBE_TC

__all__ = [
    "Camera",
    "cube_face_view",
    "look_at",
    "ndc_to_depth",
    "ndc_to_pixel",
    "orthographic",
    "perspective",
    "pixel_to_ndc",
]


def _shaped(x, name: str, shape: tuple[int, ...], what: str):
    """Check a real array's shape (always) and finiteness (concrete values only)."""
    check_range(x, name)
    got = tuple(np.shape(x))
    if got != shape:
        raise ValueError(f"{name} must be {what} of shape {list(shape)}; got shape {list(got)}")
    return x


def _scalar(x, name: str):
    """A real scalar (shape ``()``); finite when concrete."""
    check_range(x, name)
    if np.shape(x) != ():
        raise ValueError(f"{name} must be a scalar; got shape {list(np.shape(x))}")
    return x


def _concrete(*xs) -> bool:
    return not any(is_traced(x) for x in xs)


def _stored(x, dtype) -> np.ndarray:
    """A concrete ``x`` as the ``dtype`` values computed with, in float64 NumPy (NumPy: it stays
    concrete inside a caller's ``jit``, where converting with JAX would give a tracer)."""
    with np.errstate(over="ignore", under="ignore"):
        return np.asarray(np.asarray(x, np.float64).astype(dtype), np.float64)


def _as(x, name: str, dtype, *, positive: bool = False) -> jax.Array:
    """``x`` as a ``dtype`` array, checked first (concrete values) to survive the conversion:
    a float64 value beyond float32's range would become inf, and with ``positive`` one below
    its smallest subnormal would become 0."""
    if _concrete(x):
        orig, got = np.asarray(x, np.float64), _stored(x, dtype)
        bad = ~np.isfinite(got) | (positive & (got == 0) & (orig != 0))
        if bad.any():
            fi = np.finfo(dtype)
            low = f", positive values from {float(fi.smallest_subnormal):.3g}" if positive else ""
            raise ValueError(
                f"{name} must be representable in {np.dtype(dtype).name} (the dtype computed in: "
                f"magnitudes up to {float(fi.max):.3g}{low}); got {float(orig[bad].flat[0]):.6g}; "
                "rescale or enable jax_enable_x64"
            )
    return as_float(x, dtype)


# ---- matrices ------------------------------------------------------------------------------


def look_at(
    eye: Float[ArrayLike, " 3"],
    target: Float[ArrayLike, " 3"],
    up: Float[ArrayLike, " 3"] = (0.0, 1.0, 0.0),
) -> Float[Array, "4 4"]:
    """The world-to-eye (view) matrix of a camera at ``eye`` looking at ``target``: gluLookAt.

    With ``f = normalize(target - eye)``, ``s = normalize(f x up)`` and ``u = s x f``, the matrix
    has rows ``(s, -s.eye)``, ``(u, -u.eye)``, ``(-f, f.eye)`` and ``(0, 0, 0, 1)``: it moves
    ``eye`` to the origin, ``target`` onto the -Z axis at distance ``|target - eye|``, and
    ``up`` into the upper half of the eye's YZ plane.  The rotation part is orthonormal with
    determinant +1.  ``up`` need not be unit length or perpendicular to the view direction.

    **Arguments:** ``eye``, ``target``, ``up``: world-space ``[3]`` vectors (one camera; use
    ``jax.vmap`` for many).

    **Raises** ``ValueError`` (concrete inputs) if ``eye == target``, ``up`` is zero, or ``up``
    is parallel to the view direction (the sine of the angle between them below ``sqrt(eps)``
    of the dtype, where the side vector ``s`` would lose half its digits).  Traced degenerate
    inputs give zero rows in place of the undefined axes.
    """
    dtype = float_dtype(eye, target, up)
    e = _as(_shaped(eye, "eye", (3,), "a point"), "eye", dtype)
    t = _as(_shaped(target, "target", (3,), "a point"), "target", dtype)
    u0 = _as(_shaped(up, "up", (3,), "a vector"), "up", dtype)
    if _concrete(eye, target, up):
        # On the values computed with (in float32 two distinct float64 points may coincide).
        e64, t64, u64 = (_stored(a, dtype) for a in (eye, target, up))
        d = t64 - e64
        if not np.any(d):
            raise ValueError(f"eye and target must differ; both are {e64.tolist()}")
        if not np.any(u64):
            raise ValueError("up must be a non-zero vector; got (0, 0, 0)")
        sin = np.linalg.norm(np.cross(d / np.linalg.norm(d), u64 / np.linalg.norm(u64)))
        if sin < math.sqrt(float(jnp.finfo(dtype).eps)):
            raise ValueError(
                f"up must not be parallel to the view direction target - eye; got up = "
                f"{u64.tolist()} and target - eye = {d.tolist()} (sine of the angle {sin:.3g})"
            )
    return _look_at(e, t, u0)


@_programs.jit
def _look_at(e: jax.Array, t: jax.Array, up: jax.Array) -> jax.Array:
    # One compiled kernel per dtype (eagerly, op-by-op dispatch costs more than the maths).
    f = safe_normalize(t - e)
    s = safe_normalize(jnp.cross(f, up))
    u = jnp.cross(s, f)
    rot = jnp.stack([s, u, -f])
    bottom = jnp.zeros((1, 4), e.dtype).at[0, 3].set(1)
    return jnp.concatenate([jnp.concatenate([rot, -(rot @ e)[:, None]], 1), bottom])


def perspective(fov_y, aspect, near, far) -> Float[Array, "4 4"]:
    """gluPerspective's projection matrix.

    **Arguments:** ``fov_y`` the full vertical field of view **in radians** (gluPerspective
    takes degrees), in (0, pi); ``aspect`` width / height of the image, > 0; ``near`` and
    ``far`` the distances to the clipping planes, ``0 < near < far``.  Each a real scalar.

    With ``f = cot(fov_y / 2)`` the matrix is::

        [f / aspect, 0,  0,                            0                          ]
        [0,          f,  0,                            0                          ]
        [0,          0,  (far + near) / (near - far),  2 far near / (near - far)  ]
        [0,          0,  -1,                           0                          ]

    A point on the near plane (eye z = -near) maps to NDC z = -1 (depth 0) and one on the far
    plane to NDC z = +1 (depth 1); the point straight ahead maps to NDC (0, 0).  Invalid traced
    values give non-finite or meaningless entries.
    """
    dtype = float_dtype(fov_y, aspect, near, far)
    for x, name in ((fov_y, "fov_y"), (aspect, "aspect"), (near, "near"), (far, "far")):
        _scalar(x, name)
    check_range(fov_y, "fov_y", lo=0.0, hi=math.pi, lo_open=True, hi_open=True, meaning="radians")
    check_range(aspect, "aspect", lo=0.0, lo_open=True, meaning="width / height")
    check_range(near, "near", lo=0.0, lo_open=True, meaning="distance to the near plane")
    args = [
        _as(x, name, dtype, positive=True)
        for x, name in ((fov_y, "fov_y"), (aspect, "aspect"), (near, "near"), (far, "far"))
    ]
    # On the values computed with (distinct in float64 may be equal in float32).
    if _concrete(near, far) and not _stored(far, dtype) > _stored(near, dtype):
        raise ValueError(
            f"far must be greater than near (in {np.dtype(dtype).name}); got near = {near!r}, "
            f"far = {far!r}"
        )
    return _perspective(*args)


@_programs.jit
def _perspective(fov, a, n, fa):
    f = 1 / jnp.tan(fov / 2)
    z = jnp.zeros_like(f)
    return jnp.stack(
        [
            jnp.stack([f / a, z, z, z]),
            jnp.stack([z, f, z, z]),
            jnp.stack([z, z, (fa + n) / (n - fa), 2 * fa * n / (n - fa)]),
            jnp.stack([z, z, -jnp.ones_like(f), z]),
        ]
    )


def orthographic(left, right, bottom, top, near, far) -> Float[Array, "4 4"]:
    """glOrtho's projection matrix.

    Maps the eye-space box ``[left, right] x [bottom, top] x [-near, -far]`` (``near`` and
    ``far`` are distances in front of the camera, and may be negative, as in glOrtho) onto the
    NDC cube, ``z = -near`` to NDC z = -1 (depth 0) and ``z = -far`` to +1 (depth 1)::

        [2 / (r - l),  0,            0,             -(r + l) / (r - l)]
        [0,            2 / (t - b),  0,             -(t + b) / (t - b)]
        [0,            0,            -2 / (f - n),  -(f + n) / (f - n)]
        [0,            0,            0,             1                 ]

    **Raises** ``ValueError`` (concrete inputs) if ``left == right``, ``bottom == top`` or
    ``near == far`` (where glOrtho reports GL_INVALID_VALUE).
    """
    args = {"left": left, "right": right, "bottom": bottom, "top": top, "near": near, "far": far}
    for name, x in args.items():
        _scalar(x, name)
    dtype = float_dtype(*args.values())
    conv = {name: _as(x, name, dtype) for name, x in args.items()}
    for lo, hi in (("left", "right"), ("bottom", "top"), ("near", "far")):
        if _concrete(args[lo], args[hi]) and _stored(args[lo], dtype) == _stored(args[hi], dtype):
            raise ValueError(
                f"{lo} and {hi} must differ (in {np.dtype(dtype).name}); got {args[lo]!r} and "
                f"{args[hi]!r}"
            )
    return _orthographic(*conv.values())


@_programs.jit
def _orthographic(l, r, b, t, n, f):  # noqa: E741
    z, one = jnp.zeros_like(l), jnp.ones_like(l)
    return jnp.stack(
        [
            jnp.stack([2 / (r - l), z, z, -(r + l) / (r - l)]),
            jnp.stack([z, 2 / (t - b), z, -(t + b) / (t - b)]),
            jnp.stack([z, z, -2 / (f - n), -(f + n) / (f - n)]),
            jnp.stack([z, z, z, one]),
        ]
    )


# ---- image coordinates -----------------------------------------------------------------------


def _xy(x, name: str) -> jax.Array:
    check_range(x, name)
    a = _as(x, name, float_dtype(x))
    if a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(f"{name} must have shape [..., 2]; got {list(a.shape)}")
    return a


def ndc_to_pixel(
    ndc: Float[ArrayLike, "*batch 2"], shape: tuple[int, int]
) -> Float[Array, "*batch 2"]:
    """NDC ``(x, y)`` -> pixel coordinates ``(x, y)`` (column, row) of an image of ``shape``
    ``(H, W)``.

    ``x_pixel = (x + 1) W / 2`` and ``y_pixel = (1 - y) H / 2`` (row 0 at the top, NDC y = +1);
    pixel ``(i, j)`` covers ``[j, j + 1) x [i, i + 1)`` and its centre is ``(j + 1/2, i + 1/2)``,
    so ``floor`` gives the column and row a point falls in.  Inverse of :func:`pixel_to_ndc`.
    """
    h, w = check_resolution(shape)
    p = _xy(ndc, "ndc")
    return jnp.stack([(p[..., 0] + 1) * (w / 2), (1 - p[..., 1]) * (h / 2)], axis=-1)


def pixel_to_ndc(
    pixel: Float[ArrayLike, "*batch 2"], shape: tuple[int, int]
) -> Float[Array, "*batch 2"]:
    """Pixel coordinates ``(x, y)`` (column, row) of an image of ``shape`` ``(H, W)`` -> NDC
    ``(x, y)``.

    ``x = 2 x_pixel / W - 1`` and ``y = 1 - 2 y_pixel / H``: the centre ``(j + 1/2, i + 1/2)``
    of pixel ``(i, j)`` maps to ``(-1 + (2 j + 1) / W, 1 - (2 i + 1) / H)``.  Inverse of
    :func:`ndc_to_pixel`.
    """
    h, w = check_resolution(shape)
    p = _xy(pixel, "pixel")
    return jnp.stack([p[..., 0] * (2 / w) - 1, 1 - p[..., 1] * (2 / h)], axis=-1)


def ndc_to_depth(z_ndc: Float[ArrayLike, "*batch"]) -> Float[Array, "*batch"]:
    """Window depth ``(z_ndc + 1) / 2`` (``glDepthRange(0, 1)``): 0 at the near plane, 1 at far."""
    check_range(z_ndc, "z_ndc")
    z = _as(z_ndc, "z_ndc", float_dtype(z_ndc))
    return (z + 1) / 2


# ---- the camera ------------------------------------------------------------------------------


def _matrix(x, name: str) -> jax.Array:
    if not hasattr(x, "shape"):
        x = np.asarray(x)
    if tuple(x.shape) != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix; got shape {list(x.shape)}")
    check_range(x, name)
    return x


class Camera(eqx.Module):
    """A camera: an OpenGL view matrix and projection matrix.

    **Fields:** ``view`` ``[4, 4]``, world to eye space (an affine transform: its last row is
    ``(0, 0, 0, 1)``, for example :func:`look_at`); ``projection`` ``[4, 4]``, eye to clip space
    (:func:`perspective`, :func:`orthographic` or any invertible matrix).  Both are stored in one
    floating dtype (float32 unless either is given as float64 with x64 on).

    A Camera is a pytree: it can be passed through ``jit``, stacked and ``vmap``-ed, and
    differentiated in its matrices.  Pixel methods use the module's image convention (row 0 at
    the top of the image, NDC y = +1).

    **Raises** ``ValueError`` (concrete matrices) for a wrong shape, a non-finite entry, a view
    whose last row is not ``(0, 0, 0, 1)``, or a singular matrix.
    """

    view: Float[Array, "4 4"]
    projection: Float[Array, "4 4"]

    def __init__(self, view: Float[ArrayLike, "4 4"], projection: Float[ArrayLike, "4 4"]):
        view, projection = _matrix(view, "view"), _matrix(projection, "projection")
        dtype = float_dtype(view, projection)
        stored = {
            "view": _as(view, "view", dtype),
            "projection": _as(projection, "projection", dtype),
        }
        for m, name in ((view, "view"), (projection, "projection")):
            if is_traced(m):
                continue
            a = _stored(m, dtype)  # the values stored (and computed with)
            if name == "view" and not np.array_equal(a[3], [0.0, 0.0, 0.0, 1.0]):
                raise ValueError(
                    f"view must be an affine world-to-eye transform with last row (0, 0, 0, 1); "
                    f"got {a[3].tolist()}"
                )
            if np.linalg.cond(a) > 1e12:
                raise ValueError(f"{name} must be invertible; got a singular matrix")
        self.view = stored["view"]
        self.projection = stored["projection"]

    @classmethod
    def look_at(
        cls,
        eye: Float[ArrayLike, " 3"],
        target: Float[ArrayLike, " 3"],
        up: Float[ArrayLike, " 3"] = (0.0, 1.0, 0.0),
        fov_y=math.pi / 3,
        aspect=1.0,
        near=0.1,
        far=100.0,
    ) -> Camera:
        """A perspective camera: ``Camera(look_at(eye, target, up), perspective(...))``.

        ``fov_y`` is the full vertical field of view in radians (default pi/3, 60 degrees);
        ``aspect`` is width / height; ``near`` and ``far`` are the clipping distances.
        """
        return cls(look_at(eye, target, up), perspective(fov_y, aspect, near, far))

    @property
    def world_to_clip(self) -> Float[Array, "4 4"]:
        """``projection @ view``: world points (column vectors) to clip space."""
        return self.projection @ self.view

    @property
    def clip_to_world(self) -> Float[Array, "4 4"]:
        """The inverse of :attr:`world_to_clip` (``inv(view) @ inv(projection)``)."""
        return jnp.linalg.inv(self.view) @ jnp.linalg.inv(self.projection)

    @property
    def eye(self) -> Float[Array, " 3"]:
        """The camera's position: the world point the view matrix maps to the eye-space origin."""
        return -jnp.linalg.solve(self.view[:3, :3], self.view[:3, 3])

    def project(self, points: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 4"]:
        """World points ``[..., 3]`` -> homogeneous clip coordinates ``[..., 4]`` (no divide).

        NDC are ``clip[..., :3] / clip[..., 3:]`` (for points in front of a perspective camera
        ``w`` is their distance along the view axis, > 0).
        """
        check_range(points, "points")
        dtype = float_dtype(points, self.view)
        p = _as(points, "points", dtype)
        if p.ndim < 1 or p.shape[-1] != 3:
            raise ValueError(f"points must have shape [..., 3]; got {list(p.shape)}")
        return _project(self, p)

    def ray_directions(self, shape: tuple[int, int]) -> Float[Array, "H W 3"]:
        """Unit world-space directions of the rays through the pixel centres, ``[H, W, 3]``.

        Pixel ``(i, j)`` (row 0 at the top) is at NDC ``x = -1 + (2 j + 1) / W``,
        ``y = 1 - (2 i + 1) / H``; its ray runs from the near plane into the scene through
        that point, so ``eye + t * direction`` projects onto the pixel centre for every
        ``t > 0`` (perspective).  For an orthographic camera every direction is the view
        direction; the rays then start at different points of the near plane.

        The directions are computed in eye space and turned into the world with the view's
        linear part, so they stay accurate however far the camera is from the origin.
        """
        h, w = check_resolution(shape)
        # [H, W, 3] results and a few [H, W, 4] temporaries (unprojections, normalization).
        check_memory(
            64 * jnp.dtype(self.view.dtype).itemsize * h * w,
            f"ray directions for {h} x {w} pixels",
            hint="use a smaller shape",
        )
        return _ray_directions(self, h, w)


@_programs.jit
def _project(cam: Camera, p: jax.Array) -> jax.Array:
    # One compiled program (eagerly, each operation would be compiled, or loaded, on its own).
    m = cam.world_to_clip.astype(p.dtype)
    return p @ m[:, :3].T + m[:, 3]


@_programs.jit
def _ray_directions(cam: Camera, h: int, w: int) -> jax.Array:
    # Compiled once per camera dtype and resolution (also when called eagerly).
    dtype = cam.view.dtype
    x = -1 + (2 * jnp.arange(w, dtype=dtype) + 1) / w
    y = 1 - (2 * jnp.arange(h, dtype=dtype) + 1) / h
    xx, yy = jnp.broadcast_to(x[None, :], (h, w)), jnp.broadcast_to(y[:, None], (h, w))
    inv_p = jnp.linalg.inv(cam.projection)

    def unproject(z):
        clip = jnp.stack([xx, yy, jnp.full((h, w), z, dtype), jnp.ones((h, w), dtype)], -1)
        e = clip @ inv_p.T
        return e[..., :3] / e[..., 3:]

    # Near plane (NDC z = -1) to mid-depth (z = 0, eye depth 2 far near / (far + near) for a
    # perspective): both finite and well conditioned even when far / near exceeds 1 / eps,
    # where the far plane's unprojection in float32 divides by zero.
    d_eye = unproject(0.0) - unproject(-1.0)
    # world d = A^-1 d_eye for the view's linear part A: rows of d_eye times A^-T.
    d = d_eye @ jnp.linalg.inv(cam.view[:3, :3]).T
    return safe_normalize(d)


def cube_face_view(face: int, center) -> np.ndarray:
    """The world-to-eye matrix ``[4, 4]`` (float64) of GL cube face ``face`` seen from
    ``center``: a 90-degree view along the GL table's major axis ``ma`` with image columns
    along ``sc`` and rows along ``tc`` (row 0 at ``t = 0``; the
    table of ``fresnelfit.envmap._sampling``), so that texel ``(i, j)`` of a face is
    the pixel whose ray is that texel's direction.  A mirrored camera (determinant -1), which
    only flips triangle winding."""
    sc, tc, ma = (np.asarray(b, np.float64)[face] for b in (CUBE_SC, CUBE_TC, CUBE_MA))
    rot = np.stack([sc, -tc, -ma])  # eye x = sc, eye y = -tc (row 0 at t = 0), looks along ma
    view = np.eye(4)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ np.asarray(center, np.float64)
    return view
