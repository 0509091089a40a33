r"""Rendering scenes with the JAX rasterizer: camera views and dynamic reflection maps.

A :class:`Scene` is a triangle mesh with per-vertex attributes; its *shader* (pluggable) turns
the per-pixel inputs into radiance.  :func:`render` draws it from a camera;
:func:`render_cube` and :func:`render_dual_paraboloid` draw it from a reflector's centre into a
:class:`~fresnelfit.envmap.CubeMap` or :class:`~fresnelfit.envmap.DualParaboloid` that samples
correctly with the maps' own lookups (render to texture, as the lecture does with FBOs).

**Shading.**  A scene's shader is either a :mod:`fresnelfit.shading` shader (``Coated``,
``Plastic``: a Module called with the interpolated unit normal and the view direction, whose
material and environment are pytree leaves) or a function ``shader(inputs) -> [..., C]`` of a
:class:`ShadingInputs` (world ``position``, unit ``normal``, ``attributes`` and ``view`` of each
sample); the default shader returns the attributes (per-vertex colours).  Samples no triangle
covers get ``background`` (a constant or an environment map looked up along the sample's ray).
Everything after rasterization is one compiled function per scene structure, so changing a
material value neither retraces nor recompiles.

**Pixels and samples.**  ``supersample=k`` rasterizes and shades ``k x k`` samples per pixel at
sub-pixel centres (a ``kH x kW`` image with the same camera) and averages them with equal weight:
the box reconstruction filter.  ``view`` is ``-ray`` for a camera (exact at each sample,
perspective or orthographic) and the unit vector toward the centre for the reflection maps.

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

from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from . import _programs, raster
from . import camera as _camera
from ._validate import check_range, check_resolution, is_traced
from .envmap import AbstractEnvMap, CubeMap, DualParaboloid
from .envmap._sampling import CUBE_MA, CUBE_SC, CUBE_TC
from .mesh import Mesh
from .shading import AbstractShader, Environment

__all__ = [
    "RenderOutput",
    "Scene",
    "ShadingInputs",
    "ViewSamples",
    "render",
    "render_buffers",
    "render_cube",
    "render_dual_paraboloid",
    "shade_samples",
    "view_samples",
]


class ShadingInputs(NamedTuple):
    """What a shader function sees at each sample: world ``position`` ``[..., 3]``, unit
    ``normal`` ``[..., 3]`` (None without mesh normals), the scene's interpolated
    ``attributes`` ``[..., K]`` (None without attributes) and the unit ``view`` direction
    ``[..., 3]`` from the surface point toward the eye (toward the centre for
    :func:`render_cube` and :func:`render_dual_paraboloid`).  At samples no triangle covers,
    ``normal`` equals ``view`` and ``position``/``attributes`` are 0 (the background replaces
    what the shader returns there)."""

    position: Float[Array, "*batch 3"]
    normal: Float[Array, "*batch 3"] | None
    attributes: Float[Array, "*batch K"] | None
    view: Float[Array, "*batch 3"]


class RenderOutput(NamedTuple):
    """An image and the per-pixel buffers fitting needs (:func:`render_buffers`).

    Every buffer is the mean over the pixel's *covered* samples (``supersample**2`` per pixel),
    directions renormalized: ``coverage`` ``[H, W]`` the fraction of covered samples (0 to 1),
    ``position`` ``[H, W, 3]`` world points, ``normal`` ``[H, W, 3]`` (None without mesh
    normals), ``depth`` ``[H, W]`` window depth in [0, 1], ``view`` ``[H, W, 3]`` toward the
    eye, ``reflection`` ``[H, W, 3]`` = ``reflect(view, normal)`` toward the environment (None
    without normals) and ``fresnel`` ``[H, W, c]`` the shader's Fresnel term (None unless the
    shader is a :class:`~fresnelfit.shading.AbstractShader`).  Pixels with no covered sample
    hold 0, depth 1.  ``image`` ``[H, W, C]`` is what :func:`render` returns.
    """

    image: Float[Array, "H W C"]
    coverage: Float[Array, "H W"]
    position: Float[Array, "H W 3"]
    normal: Float[Array, "H W 3"] | None
    depth: Float[Array, "H W"]
    view: Float[Array, "H W 3"]
    reflection: Float[Array, "H W 3"] | None
    fresnel: Float[Array, "H W c"] | None


def _default_shader(inputs: ShadingInputs) -> jax.Array:
    return inputs.attributes


class Scene(eqx.Module):
    """A mesh, a ``shader`` and optional per-vertex ``attributes`` ``[V, K]`` (float32).

    ``shader`` is one of
    * a :class:`~fresnelfit.shading.AbstractShader` (``Coated``, ``Plastic``): called as
      ``shader(normal, view)``; the mesh needs normals.  The shader is a pytree field, so its
      material and environment are leaves: ``jax.grad`` reaches them and changing a value does
      not recompile (a scene is one compiled function per structure);
    * any callable ``shader(inputs: ShadingInputs) -> [..., C]`` (an ``equinox.Module``'s array
      fields are leaves too; a plain function is static);
    * ``None``: the attributes themselves (per-vertex colours; ``K >= 1``).

    **Raises** ``TypeError`` for a mesh that is not a :class:`~fresnelfit.mesh.Mesh`,
    attributes that are not real numbers (complex, bool, text) or a shader that is not
    callable; ``ValueError`` for attributes not of shape ``[V, K]`` or (concrete) holding NaN,
    Inf or values beyond float32's range, for no shader and no attributes, and for an
    environment shader on a mesh without normals.
    """

    mesh: Mesh
    shader: Any
    attributes: Float[Array, "V K"] | None

    def __init__(self, mesh: Mesh, shader=None, attributes: Float[ArrayLike, "V K"] | None = None):
        if not isinstance(mesh, Mesh):
            raise TypeError(f"mesh must be a fresnelfit.mesh.Mesh; got {type(mesh).__name__}")
        if shader is not None and not callable(shader):
            hint = (
                " (per-vertex attributes go third: Scene(mesh, shader, attributes), or "
                "Scene(mesh, attributes=...))"
                if isinstance(shader, np.ndarray | jax.Array | list | tuple)
                else ""
            )
            raise TypeError(
                "shader must be a fresnelfit.shading shader or a callable "
                f"(ShadingInputs -> [H, W, C]); got {type(shader).__name__}{hint}"
            )
        if isinstance(shader, AbstractShader) and mesh.normals is None:
            raise ValueError(
                f"{type(shader).__name__} shades with the surface normal: the mesh needs "
                "normals (Mesh(vertices, faces, normals) or mesh.vertex_normals)"
            )
        if attributes is None:
            if shader is None:
                raise ValueError(
                    "a Scene needs a shader or per-vertex attributes (the default shader "
                    "returns the attributes)"
                )
            self.attributes = None
        else:
            a = _real(attributes, "attributes")
            if a.ndim != 2 or a.shape[0] != mesh.vertices.shape[0]:
                raise ValueError(
                    f"attributes must have shape [V, K] with V = {mesh.vertices.shape[0]} (one "
                    f"row per vertex); got {tuple(a.shape)}"
                )
            self.attributes = _finite_float32(a, attributes, "attributes")
        self.mesh = mesh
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


def _check_camera(camera) -> _camera.Camera:
    if not isinstance(camera, _camera.Camera):
        raise TypeError(
            f"camera must be a fresnelfit.camera.Camera; got {type(camera).__name__} (build one "
            "with Camera.look_at or Camera(view, projection))"
        )
    return camera


def _check_supersample(supersample) -> int:
    if isinstance(supersample, bool) or not isinstance(supersample, int | np.integer):
        raise TypeError(
            "supersample must be an int (samples per pixel along each axis, 1 to 64); got "
            f"{type(supersample).__name__} {supersample!r}"
        )
    if not 1 <= supersample <= 64:
        raise ValueError(
            "supersample must be an int from 1 to 64 (samples per pixel along each axis); got "
            f"{supersample!r}"
        )
    return int(supersample)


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
            f"inputs are [H, W, ...] per-sample arrays); got {list(out.shape)}"
        )
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise TypeError(f"{name} must return floating-point colours; got dtype {out.dtype}")
    return out


def _as_background(background):
    """A map, an :class:`~fresnelfit.shading.Environment` or a checked constant array."""
    if isinstance(background, AbstractEnvMap | Environment):
        return background
    bg = _real(background, "background")
    check_range(bg, "background")
    return jnp.asarray(bg, jnp.float32)


def _background(bg, directions, colour: jax.Array, k: int) -> jax.Array:
    """The background radiance of every sample ``[kH, kW, C]`` (``directions`` the samples'
    world rays, for a map)."""
    c = colour.shape[-1]
    if isinstance(bg, AbstractEnvMap | Environment):
        out = bg.sample(directions) if isinstance(bg, AbstractEnvMap) else bg.radiance(directions)
        if out.shape[-1] != c:
            raise ValueError(f"background map has {out.shape[-1]} channels; the shader returns {c}")
        return out.astype(colour.dtype)
    h, w = colour.shape[0] // k, colour.shape[1] // k
    shape = tuple(bg.shape)
    # A scalar, one value per channel, or one per pixel (and channel): nothing else, so that
    # no shape is accepted at one supersample and refused at another.
    ok = shape in ((), (1,), (c,), (h, w, 1), (h, w, c))
    if not ok:
        raise ValueError(
            f"background must be a scalar, [C] = [{c}] or [H, W, C] = [{h}, {w}, {c}] (it "
            f"fills pixels no triangle covers), or an environment map; got shape {list(shape)}"
        )
    if len(shape) == 3 and k > 1:
        bg = jnp.repeat(jnp.repeat(bg, k, axis=0), k, axis=1)  # one value per pixel
    return jnp.broadcast_to(bg.astype(colour.dtype), colour.shape)


def _unit_or(x: jax.Array, fallback: jax.Array, keep: jax.Array) -> jax.Array:
    """``x`` normalized where ``keep`` and its length is positive; ``fallback`` elsewhere."""
    n2 = jnp.sum(x * x, -1, keepdims=True)
    ok = keep[..., None] & (n2 > 0)
    return jnp.where(ok, x * jax.lax.rsqrt(jnp.where(ok, n2, 1.0)), fallback)


def _box(x: jax.Array, k: int) -> jax.Array:
    """Mean over each pixel's ``k x k`` samples: ``[kH, kW, ...] -> [H, W, ...]``."""
    if k == 1:
        return x
    h, w = x.shape[0] // k, x.shape[1] // k
    return x.reshape(h, k, w, k, *x.shape[2:]).mean(axis=(1, 3))


@_programs.jit
def _shade(scene: Scene, fragments, view, rays, bg, k: int, buffers: bool):
    """Shade every sample and resolve the pixels (one compiled function per scene structure,
    sample grid and background kind; material values are traced leaves).

    ``view`` is ``[kH, kW, 3]`` (toward the eye) or, for a point of view, the ``[3]`` centre;
    ``rays`` are the samples' world ray directions (for a background map)."""
    mesh, mask = scene.mesh, fragments.mask
    position = raster.interpolate(mesh.vertices, fragments, mesh.faces)
    up = jnp.zeros_like(position).at[..., 2].set(1.0)
    if view.ndim == 1:  # toward a centre
        view = _unit_or(view.astype(position.dtype) - position, up, mask)
    normal = None
    if mesh.normals is not None:
        normal = _unit_or(raster.interpolate(mesh.normals, fragments, mesh.faces), view, mask)
    attributes = None
    if scene.attributes is not None:
        attributes = raster.interpolate(scene.attributes, fragments, mesh.faces)
    shader = scene.shader
    if isinstance(shader, AbstractShader):
        colour = shader(normal, view)
    else:
        colour = shader(ShadingInputs(position, normal, attributes, view))
    colour = _check_colour(scene, colour, fragments.triangle_id.shape)
    background = _background(bg, rays, colour, k)
    image = _box(jnp.where(mask[..., None], colour, background), k)
    if not buffers:
        return image
    m = mask.astype(position.dtype)
    count = _box(m, k)
    safe = jnp.where(count > 0, count, 1.0)

    def mean(x):
        return _box(x * m[..., None], k) / safe[..., None]

    def unit_mean(x):
        x = mean(x)
        return _unit_or(x, jnp.zeros_like(x), count > 0)

    reflection = fresnel = None
    if normal is not None:
        reflection = unit_mean(2 * jnp.sum(normal * view, -1, keepdims=True) * normal - view)
    if isinstance(shader, AbstractShader):
        fresnel = mean(shader.buffers(normal, view).fresnel)
    return RenderOutput(
        image=image,
        coverage=count,
        position=mean(position),
        normal=None if normal is None else unit_mean(normal),
        depth=jnp.where(count > 0, mean(fragments.depth[..., None])[..., 0], 1.0),
        view=unit_mean(view),
        reflection=reflection,
        fresnel=fresnel,
    )


def _camera_view(scene, camera, resolution, supersample, background, buffers, kw):
    _check_scene(scene)
    _check_camera(camera)
    h, w = check_resolution(resolution)
    k = _check_supersample(supersample)
    fine = check_resolution((k * h, k * w))
    bg = _as_background(background)
    fragments = raster.rasterize(camera.project(scene.mesh.vertices), scene.mesh.faces, fine, **kw)
    rays = camera.ray_directions(fine)
    return _shade(scene, fragments, -rays, rays, bg, k, buffers)


def _shared_capacities(clips, faces, resolution, kw, clip_distances=None) -> dict:
    """``kw`` with one ``max_tile_pairs`` and ``max_clipped_triangles`` for several views of one
    mesh (``clips``: their clip positions): the largest any view needs
    (:func:`fresnelfit.raster.capacities`), unless ``kw`` gives them.  By default each view's
    own need would be a static shape of its own, compiled on its own (six compilations of the
    rasterizer for a cube map); shared, the views compile once."""
    if "max_tile_pairs" in kw and "max_clipped_triangles" in kw:
        return kw
    pairs, clipped = raster.capacities(
        jnp.stack(clips),
        faces,
        resolution,
        cull_backfaces=kw.get("cull_backfaces", False),
        clip_distance=None if clip_distances is None else jnp.stack(clip_distances),
    )
    return {"max_tile_pairs": pairs, "max_clipped_triangles": clipped, **kw}


def render(
    scene: Scene,
    camera: _camera.Camera,
    resolution: tuple[int, int],
    *,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> Float[Array, "H W C"]:
    """The scene seen by ``camera``: ``[H, W, C]`` radiance, row 0 at the top (keyword
    arguments go to :func:`fresnelfit.raster.rasterize`).

    ``supersample=k`` shades ``k x k`` samples per pixel, at the centres of a ``k x k`` grid of
    sub-pixels, and averages them with equal weight: a box filter over the pixel's square (as
    Mitsuba's ``box`` reconstruction filter), which anti-aliases silhouettes and sharp
    reflections.  ``background`` fills the samples no triangle covers: a finite scalar,
    ``[C]`` or ``[H, W, C]`` (one value per pixel), or an environment map
    (:class:`~fresnelfit.envmap.AbstractEnvMap` or :class:`~fresnelfit.shading.Environment`),
    looked up along each sample's camera ray.  The shader must return a floating
    ``[kH, kW, C]`` array (``C >= 1``) for its ``[kH, kW, ...]`` inputs.

    Differentiable (``jax.grad``, ``eqx.filter_grad``) in the shader's parameters, the
    environment's texels and the mesh's vertices (through the barycentrics; coverage itself is
    piecewise constant).  Batches of materials or cameras go through ``eqx.filter_vmap``.

    **Raises** ``TypeError`` for a scene that is not a :class:`Scene`, a camera that is not a
    :class:`~fresnelfit.camera.Camera`, or a shader output that is not a floating array;
    ``ValueError`` (naming the shader and the expected shape) for a shader output of another
    shape, a bad resolution, supersample or background; and what
    :func:`fresnelfit.raster.rasterize` raises, including
    :class:`~fresnelfit._validate.RequestTooLargeError` for an image too large for the
    machine's memory.  Under ``jit`` the shapes are still checked; values (a NaN background)
    are not.
    """
    return _camera_view(scene, camera, resolution, supersample, background, False, kw)


def render_buffers(
    scene: Scene,
    camera: _camera.Camera,
    resolution: tuple[int, int],
    *,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> RenderOutput:
    """:func:`render` and, beside the image, the per-pixel buffers of a :class:`RenderOutput`
    (coverage, position, normal, depth, view and reflection directions, the Fresnel term).
    Arguments and errors as :func:`render`."""
    return _camera_view(scene, camera, resolution, supersample, background, True, kw)


class ViewSamples(eqx.Module):
    """What an environment shader needs of one camera view, for a fixed geometry: the unit
    ``normal`` and ``view`` direction of every sample ``[kH, kW, 3]``, the coverage ``mask``
    ``[kH, kW]`` and the ``background`` radiance of every sample ``[kH, kW, C]``
    (``supersample`` = k).  Made by :func:`view_samples`, shaded by :func:`shade_samples`;
    a pytree, so it is passed through ``jit``/``vmap`` as data."""

    normal: Float[Array, "kH kW 3"]
    view: Float[Array, "kH kW 3"]
    mask: Bool[Array, "kH kW"]
    background: Float[Array, "kH kW C"]
    supersample: int = eqx.field(static=True)


def view_samples(
    mesh: Mesh,
    camera: _camera.Camera,
    resolution: tuple[int, int],
    *,
    channels: int,
    supersample: int = 1,
    background=0.0,
    **kw,
) -> ViewSamples:
    """Rasterize ``mesh`` (with normals) once for ``camera`` and keep what shading needs
    (:class:`ViewSamples`), so that many materials can be shaded on the same view without
    rasterizing again: ``shade_samples(view_samples(mesh, ...), shader)`` equals
    ``render(Scene(mesh, shader), ...)`` for an environment shader.  ``channels`` is the
    shader's output channel count (for a constant ``background``); the other arguments are
    :func:`render`'s."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a fresnelfit.mesh.Mesh; got {type(mesh).__name__}")
    if mesh.normals is None:
        raise ValueError("mesh needs normals to be shaded (mesh.vertex_normals)")
    _check_camera(camera)
    if isinstance(channels, bool) or not isinstance(channels, int | np.integer) or channels < 1:
        raise ValueError(f"channels must be a positive int; got {channels!r}")
    h, w = check_resolution(resolution)
    k = _check_supersample(supersample)
    fine = check_resolution((k * h, k * w))
    bg = _as_background(background)
    fragments = raster.rasterize(camera.project(mesh.vertices), mesh.faces, fine, **kw)
    rays = camera.ray_directions(fine)
    view = -rays
    normal = raster.interpolate(mesh.normals, fragments, mesh.faces)
    normal = _unit_or(normal, view, fragments.mask)
    placeholder = jnp.zeros((*fine, int(channels)), jnp.float32)
    return ViewSamples(normal, view, fragments.mask, _background(bg, rays, placeholder, k), k)


def shade_samples(samples: ViewSamples, shader: AbstractShader) -> Float[Array, "H W C"]:
    """``shader(normal, view)`` at every sample of ``samples``, the background where nothing
    is covered, averaged over each pixel's ``k x k`` samples: ``[H, W, C]`` (as
    :func:`render`).  Differentiable in the shader's leaves."""
    colour = shader(samples.normal, samples.view)
    if colour.shape[-1] != samples.background.shape[-1]:
        raise ValueError(
            f"the shader returns {colour.shape[-1]} channels; the samples were made for "
            f"{samples.background.shape[-1]}"
        )
    image = jnp.where(samples.mask[..., None], colour, samples.background.astype(colour.dtype))
    return _box(image, samples.supersample)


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
    supersample: int = 1,
    background=0.0,
    **kw,
) -> CubeMap:
    """Six 90-degree views of the scene from ``center`` as a :class:`CubeMap` (GL faces) of
    ``resolution`` x ``resolution`` texels, world-aligned (its ``sample(d)`` returns what a ray
    from ``center`` in direction ``d`` sees).  ``supersample`` and ``background`` as in
    :func:`render` (a background map is looked up along each sample's ray from ``center``);
    shaders see ``view`` pointing toward ``center``."""
    _check_scene(scene)
    c = _check_center(center)
    _check_near_far(near, far)
    resolution = _check_size(resolution)
    proj = np.asarray(_camera.perspective(np.pi / 2, 1.0, near, far), np.float64)
    cams = [
        _camera.Camera(
            jnp.asarray(_cube_face_view(k, c), jnp.float32), jnp.asarray(proj, jnp.float32)
        )
        for k in range(6)
    ]
    fine = resolution * _check_supersample(supersample)
    clips = [cam.project(scene.mesh.vertices) for cam in cams]
    kw = _shared_capacities(clips, scene.mesh.faces, (fine, fine), kw)
    faces = []
    for cam in cams:
        faces.append(
            render(
                scene,
                cam,
                (resolution, resolution),
                supersample=supersample,
                background=background,
                **kw,
            )
        )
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
    supersample: int = 1,
    background=0.0,
    **kw,
) -> DualParaboloid:
    """The scene seen from ``center`` as a world-aligned :class:`DualParaboloid` of two
    ``resolution`` x ``resolution`` halves, by the lecture's per-vertex paraboloid transform
    (module docstring; tessellate the scene finely).  ``supersample`` and ``background`` as in
    :func:`render` (a background map is looked up along each sample's direction, the map's
    own ``texel_directions``); shaders see ``view`` pointing toward ``center``."""
    _check_scene(scene)
    c = _check_center(center)
    _check_near_far(near, far)
    n = _check_size(resolution)
    k = _check_supersample(supersample)
    fine = _check_size(k * n)
    bg = _as_background(background)
    rays = _paraboloid_rays(fine)
    parts = [_paraboloid_clip(scene.mesh.vertices, c, half, near, far) for half in (0, 1)]
    clips, rims = [p[0] for p in parts], [p[1] for p in parts]
    kw = _shared_capacities(clips, scene.mesh.faces, (fine, fine), kw, rims)
    halves = []
    for half, clip, rim in zip((0, 1), clips, rims, strict=True):
        fragments = raster.rasterize(clip, scene.mesh.faces, (fine, fine), clip_distance=rim, **kw)
        centre = jnp.asarray(c, jnp.float32)
        halves.append(_shade(scene, fragments, centre, rays[half], bg, k, False))
    return DualParaboloid(halves[0], halves[1])


def _paraboloid_rays(n: int) -> jax.Array:
    """``[2, n, n, 3]`` world directions of a world-aligned dual paraboloid's texel centres
    (the map's own inverse lookup, continued outside the disk)."""
    zeros = jnp.zeros((n, n, 1), jnp.float32)
    return DualParaboloid(zeros, zeros).texel_directions()
