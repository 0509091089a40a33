r"""Rendering scenes with the JAX rasterizer: camera views and dynamic reflection maps.

A :class:`Scene` is a triangle mesh with per-vertex attributes; its *shader* (pluggable) turns
the per-pixel inputs into radiance.  :func:`render` draws it from a camera;
:func:`render_cube` and :func:`render_dual_paraboloid` draw it from a reflector's centre into a
:class:`~fresnelfit.envmap.CubeMap` or :class:`~fresnelfit.envmap.DualParaboloid` that samples
correctly with the maps' own lookups (render to texture, as the lecture does with FBOs).

**Shading.**  ``shader(inputs) -> [..., C]`` receives a :class:`ShadingInputs` with the
interpolated world ``position``, unit ``normal`` (``None`` if the mesh has none) and
``attributes`` of each covered pixel; the default shader returns the attributes (per-vertex
colours).  Background pixels get ``background``.

**Cube faces.**  Face ``k`` is a 90-degree view along the GL table's major axis ``ma`` with image
columns along ``sc`` and rows along ``tc`` (row 0 at ``t = 0``), so texel ``(i, j)`` of the
result is exactly the pixel whose ray is that texel's direction.  Seen from inside, this is a
mirrored camera (its view matrix has determinant -1), which only flips triangle winding; the
views draw both windings.

**Dual paraboloid.**  The lecture's vertex transform, per vertex: transform into the map's frame
(origin at the centre), divide by ``w``, let ``l`` be the length, normalize, divide ``x`` and ``y``
by ``z + 1`` (front; ``1 - z`` mirrored for the back), set depth to ``l`` remapped from
``[near, far]`` to ``[0, 1]`` and ``w = 1``.  Triangles are clipped at the hemisphere's rim
(``z = 0``) with a clip distance.  The transform is per vertex while the paraboloid bends straight
lines, so edges are only right for small triangles: the error falls as the scene is tessellated
more finely (about quadratically in the triangles' angular size, see ``tests/test_render.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from . import camera as _camera
from . import raster
from ._validate import check_range, check_resolution, is_traced
from .envmap import CubeMap, DualParaboloid
from .envmap._sampling import CUBE_MA, CUBE_SC, CUBE_TC
from .mesh import Mesh

__all__ = ["Scene", "ShadingInputs", "render", "render_cube", "render_dual_paraboloid"]


class ShadingInputs(NamedTuple):
    """What a shader sees at each covered pixel: world ``position`` ``[..., 3]``, unit
    ``normal`` ``[..., 3]`` (None without mesh normals) and ``attributes`` ``[..., K]``."""

    position: Float[Array, "*batch 3"]
    normal: Float[Array, "*batch 3"] | None
    attributes: Float[Array, "*batch K"]


def _default_shader(inputs: ShadingInputs) -> jax.Array:
    return inputs.attributes


class Scene(eqx.Module):
    """A mesh with per-vertex ``attributes`` ``[V, K]`` (stored as float32) and a ``shader``
    (static; default: the attributes themselves, so ``K >= 1`` then).

    **Raises** ``TypeError`` for a mesh that is not a :class:`~fresnelfit.mesh.Mesh`,
    attributes that are not real numbers (complex, bool, text) or a shader that is not
    callable; ``ValueError`` for attributes not of shape ``[V, K]`` or (concrete) holding NaN,
    Inf or values beyond float32's range.
    """

    mesh: Mesh
    attributes: Float[Array, "V K"]
    shader: Callable[[ShadingInputs], jax.Array] = eqx.field(static=True)

    def __init__(self, mesh: Mesh, attributes: Float[ArrayLike, "V K"], shader=None):
        if not isinstance(mesh, Mesh):
            raise TypeError(f"mesh must be a fresnelfit.mesh.Mesh; got {type(mesh).__name__}")
        a = _real(attributes, "attributes")
        if a.ndim != 2 or a.shape[0] != mesh.vertices.shape[0]:
            raise ValueError(
                f"attributes must have shape [V, K] with V = {mesh.vertices.shape[0]} (one row "
                f"per vertex); got {tuple(a.shape)}"
            )
        a = _finite_float32(a, attributes, "attributes")
        if shader is not None and not callable(shader):
            raise TypeError(
                f"shader must be callable (ShadingInputs -> [H, W, C]); got {type(shader).__name__}"
            )
        self.mesh = mesh
        self.attributes = a
        self.shader = _default_shader if shader is None else shader


def _real(x, name: str):
    """``x`` as an array of real numbers (not bool, complex or text): a JAX array as given,
    anything else as NumPy (not yet converted); else ``TypeError``."""
    try:
        a = x if isinstance(x, jax.Array) else np.asarray(x)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be real numbers; got {x!r:.80}") from err
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be real numbers; got dtype {a.dtype}")
    return a


def _finite_float32(a, original, name: str) -> jax.Array:
    """``a`` as float32, checked first (concrete values) finite and within float32's range."""
    if not (is_traced(a) or is_traced(original)):
        v = np.asarray(a, np.float64)  # NumPy: concrete even inside a caller's jit
        bad = ~(np.abs(v) <= float(np.finfo(np.float32).max))  # NaN, inf, too large
        if bad.any():
            raise ValueError(
                f"{name} must be finite (and within float32's range); got NaN, Inf or values "
                f"beyond +-3.4e38 at {int(bad.sum())} of {bad.size} values"
            )
    return jnp.asarray(a, jnp.float32)


def _check_scene(scene) -> Scene:
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a fresnelfit.render.Scene; got {type(scene).__name__}")
    return scene


def _shader_name(shader) -> str:
    if shader is _default_shader:
        return "the default shader (the scene's attributes)"
    name = getattr(shader, "__qualname__", None) or type(shader).__name__
    return f"shader {name!r}"


def _check_colour(scene: Scene, colour, shape: tuple[int, int]) -> jax.Array:
    """The shader's output, checked: a floating ``[H, W, C]`` array with ``C >= 1``."""
    h, w = shape
    name = _shader_name(scene.shader)
    try:
        out = colour if isinstance(colour, jax.Array) else jnp.asarray(colour)
    except (TypeError, ValueError) as err:
        raise TypeError(
            f"{name} must return an array of shape [H, W, C] = [{h}, {w}, C]; got "
            f"{type(colour).__name__}"
        ) from err
    if out.ndim != 3 or out.shape[:2] != (h, w) or out.shape[2] < 1:
        raise ValueError(
            f"{name} must return shape [H, W, C] = [{h}, {w}, C] with C >= 1 channels (the "
            f"inputs are [H, W, ...] per-pixel arrays); got {list(out.shape)}"
        )
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise TypeError(f"{name} must return floating-point colours; got dtype {out.dtype}")
    return out


def _check_background(background, colour: jax.Array) -> jax.Array:
    bg = _real(background, "background")
    try:
        ok = np.broadcast_shapes(np.shape(bg), colour.shape) == colour.shape
    except ValueError:
        ok = False
    if not ok:
        h, w, c = colour.shape
        raise ValueError(
            f"background must be a scalar, [C] = [{c}] or [H, W, C] = [{h}, {w}, {c}] (it "
            f"fills pixels no triangle covers); got shape {list(bg.shape)}"
        )
    check_range(bg, "background")
    return jnp.broadcast_to(jnp.asarray(bg, colour.dtype), colour.shape)


def _shade(scene: Scene, fragments, background) -> jax.Array:
    faces = scene.mesh.faces
    position = raster.interpolate(scene.mesh.vertices, fragments, faces)
    normal = None
    if scene.mesh.normals is not None:
        n = raster.interpolate(scene.mesh.normals, fragments, faces)
        n2 = jnp.sum(n * n, -1, keepdims=True)
        normal = jnp.where(n2 > 0, n * jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1.0)), 0.0)
    attributes = raster.interpolate(scene.attributes, fragments, faces)
    colour = scene.shader(ShadingInputs(position, normal, attributes))
    colour = _check_colour(scene, colour, fragments.triangle_id.shape)
    bg = _check_background(background, colour)
    return jnp.where(fragments.mask[..., None], colour, bg)


def render(
    scene: Scene, camera: _camera.Camera, resolution: tuple[int, int], *, background=0.0, **kw
) -> Float[Array, "H W C"]:
    """The scene seen by ``camera``: ``[H, W, C]`` radiance, row 0 at the top (keyword
    arguments go to :func:`fresnelfit.raster.rasterize`).

    ``background`` (a scalar, ``[C]`` or ``[H, W, C]``, finite) fills the pixels no triangle
    covers.  The shader must return a floating ``[H, W, C]`` array (``C >= 1``) for its
    ``[H, W, ...]`` inputs.

    **Raises** ``TypeError`` for a scene that is not a :class:`Scene`, a camera that is not a
    :class:`~fresnelfit.camera.Camera`, or a shader output that is not a floating array;
    ``ValueError`` (naming the shader and the expected shape) for a shader output of another
    shape, a bad resolution or background; and what :func:`fresnelfit.raster.rasterize`
    raises, including :class:`~fresnelfit._validate.RequestTooLargeError` for an image too
    large for the machine's memory.  Under ``jit`` the shapes are still checked; values
    (a NaN background) are not.
    """
    _check_scene(scene)
    if not isinstance(camera, _camera.Camera):
        raise TypeError(
            f"camera must be a fresnelfit.camera.Camera; got {type(camera).__name__} (build one "
            "with Camera.look_at or Camera(view, projection))"
        )
    resolution = check_resolution(resolution)
    fragments = raster.rasterize(
        camera.project(scene.mesh.vertices), scene.mesh.faces, resolution, **kw
    )
    return _shade(scene, fragments, background)


def _cube_face_view(face: int, center) -> np.ndarray:
    """The world-to-eye matrix of cube face ``face`` (mirrored: see the module docstring)."""
    sc, tc, ma = (np.asarray(b, np.float64)[face] for b in (CUBE_SC, CUBE_TC, CUBE_MA))
    rot = np.stack([sc, -tc, -ma])  # eye x = sc, eye y = -tc (row 0 at t = 0), looks along ma
    view = np.eye(4)
    view[:3, :3] = rot
    view[:3, 3] = -rot @ np.asarray(center, np.float64)
    return view


def _check_center(center) -> np.ndarray:
    if is_traced(center):
        raise TypeError("center must be concrete (the views are built in NumPy); got a tracer")
    c = np.asarray(_real(center, "center"), np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be a finite 3-vector; got {center!r}")
    return c


def _check_near_far(near, far):
    for x, name in ((near, "near"), (far, "far")):
        if np.shape(x) != ():
            raise ValueError(f"{name} must be a number; got shape {list(np.shape(x))}")
    check_range(near, "near", lo=0.0, lo_open=True, meaning="distance to the near plane")
    check_range(far, "far", lo=0.0, lo_open=True, meaning="distance to the far plane")
    if not float(near) < float(far):
        raise ValueError(f"need 0 < near < far; got near={near!r}, far={far!r}")


def _check_size(resolution) -> int:
    if (
        isinstance(resolution, bool)
        or not isinstance(resolution, int | np.integer)
        or resolution < 1
    ):
        raise ValueError(f"resolution must be a positive int (texels per side); got {resolution!r}")
    return check_resolution((int(resolution), int(resolution)))[0]


def render_cube(
    scene: Scene,
    center: Float[ArrayLike, " 3"],
    resolution: int,
    *,
    near: float = 0.01,
    far: float = 100.0,
    background=0.0,
    **kw,
) -> CubeMap:
    """Six 90-degree views of the scene from ``center`` as a :class:`CubeMap` (GL faces) of
    ``resolution`` x ``resolution`` texels, world-aligned (its ``sample(d)`` returns what a ray
    from ``center`` in direction ``d`` sees)."""
    _check_scene(scene)
    c = _check_center(center)
    _check_near_far(near, far)
    resolution = _check_size(resolution)
    proj = np.asarray(_camera.perspective(np.pi / 2, 1.0, near, far), np.float64)
    faces = []
    for k in range(6):
        cam = _camera.Camera(
            jnp.asarray(_cube_face_view(k, c), jnp.float32), jnp.asarray(proj, jnp.float32)
        )
        faces.append(render(scene, cam, (resolution, resolution), background=background, **kw))
    return CubeMap(jnp.stack(faces))


def _paraboloid_clip(vertices, center, half: int, near, far):
    """The lecture's per-vertex paraboloid transform (map frame = world axes at ``center``):
    clip coordinates ``[V, 4]`` (``w = 1``) and the rim clip distance ``[V]``."""
    p = vertices - jnp.asarray(center, vertices.dtype)
    length = jnp.linalg.norm(p, axis=-1)
    d = p / jnp.where(length > 0, length, 1.0)[..., None]
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    if half == 0:  # front, z >= 0: s = 1/2 - x / (2 (1 + z)), t = 1/2 - y / (2 (1 + z))
        denom = 1 + z
        xn, yn, rim = -x / jnp.where(denom > 0, denom, 1.0), y / jnp.where(denom > 0, denom, 1.0), z
    else:  # back, z <= 0: s = 1/2 + x / (2 (1 - z)), t = 1/2 + y / (2 (1 - z))
        denom = 1 - z
        xn, yn, rim = (
            x / jnp.where(denom > 0, denom, 1.0),
            -y / jnp.where(denom > 0, denom, 1.0),
            -z,
        )
    depth = (length - near) / (far - near)
    clip = jnp.stack([xn, yn, 2 * depth - 1, jnp.ones_like(xn)], -1)
    return clip, rim


def render_dual_paraboloid(
    scene: Scene,
    center: Float[ArrayLike, " 3"],
    resolution: int,
    *,
    near: float = 0.01,
    far: float = 100.0,
    background=0.0,
    **kw,
) -> DualParaboloid:
    """The scene seen from ``center`` as a world-aligned :class:`DualParaboloid` of two
    ``resolution`` x ``resolution`` halves, by the lecture's per-vertex paraboloid transform
    (module docstring; tessellate the scene finely)."""
    _check_scene(scene)
    c = _check_center(center)
    _check_near_far(near, far)
    resolution = _check_size(resolution)
    halves = []
    for half in (0, 1):
        clip, rim = _paraboloid_clip(scene.mesh.vertices, c, half, near, far)
        fragments = raster.rasterize(
            clip, scene.mesh.faces, (resolution, resolution), clip_distance=rim, **kw
        )
        halves.append(_shade(scene, fragments, background))
    return DualParaboloid(halves[0], halves[1])
