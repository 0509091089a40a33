"""The scene a render draws, and the checks every stage shares (scene, camera, shape,
supersample, background)."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .. import camera as _camera
from .._validate import check_range, check_resolution, is_traced
from ..envmap import AbstractEnvMap
from ..lighting import Environment
from ..mesh import Mesh
from ..shading import AbstractShader, ShadingInputs

#: The most samples per pixel along each axis (``supersample``).
MAX_SUPERSAMPLE = 64


def default_shader(inputs: ShadingInputs) -> jax.Array:
    """The scene's interpolated per-vertex attributes (colours), the shader of a scene given
    none."""
    return inputs.attributes


class Scene(eqx.Module):
    """A mesh, a ``shader`` and optional per-vertex ``attributes`` ``[V, K]`` (float32).

    ``shader`` is any callable ``shader(inputs: ShadingInputs) -> [..., C]``
    (:mod:`fresnelfit.shading`'s protocol): a :class:`~fresnelfit.shading.AbstractShader`
    (``Coated``, ``Plastic``; the mesh needs normals), whose material and environment are
    pytree leaves, so ``jax.grad`` reaches them and changing a value does not recompile; an
    ``equinox.Module`` (its array fields are leaves too); a plain function (static); or
    ``None``, the attributes themselves (per-vertex colours; ``K >= 1``).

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
            a = real(attributes, "attributes")
            if a.ndim != 2 or a.shape[0] != mesh.vertices.shape[0]:
                raise ValueError(
                    f"attributes must have shape [V, K] with V = {mesh.vertices.shape[0]} (one "
                    f"row per vertex); got {tuple(a.shape)}"
                )
            self.attributes = _finite_float32(a, attributes, "attributes")
        self.mesh = mesh
        self.shader = default_shader if shader is None else shader


def real(x, name: str):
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


def check_scene(scene) -> Scene:
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a fresnelfit.render.Scene; got {type(scene).__name__}")
    return scene


def check_camera(camera) -> _camera.Camera:
    if not isinstance(camera, _camera.Camera):
        raise TypeError(
            f"camera must be a fresnelfit.camera.Camera; got {type(camera).__name__} (build one "
            "with Camera.look_at or Camera(view, projection))"
        )
    return camera


def check_supersample(supersample) -> int:
    if isinstance(supersample, bool) or not isinstance(supersample, int | np.integer):
        raise TypeError(
            f"supersample must be an int (samples per pixel along each axis, 1 to "
            f"{MAX_SUPERSAMPLE}); got {type(supersample).__name__} {supersample!r}"
        )
    if not 1 <= supersample <= MAX_SUPERSAMPLE:
        raise ValueError(
            f"supersample must be an int from 1 to {MAX_SUPERSAMPLE} (samples per pixel along "
            f"each axis); got {supersample!r}"
        )
    return int(supersample)


def check_shape(shape, supersample: int) -> tuple[tuple[int, int], tuple[int, int]]:
    """``((H, W), (kH, kW))``: the image shape and the sample grid's, both checked."""
    h, w = check_resolution(shape, "shape")
    return (h, w), check_resolution((supersample * h, supersample * w), "shape x supersample")


def check_size(size, name: str = "size") -> int:
    """A square map's texels per side (a positive int)."""
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
        raise ValueError(f"{name} must be a positive int (texels per side); got {size!r}")
    return check_resolution((int(size), int(size)), name)[0]


def as_background(background):
    """A map, an :class:`~fresnelfit.lighting.Environment` or a checked constant array."""
    if isinstance(background, AbstractEnvMap | Environment):
        return background
    bg = real(background, "background")
    check_range(bg, "background")
    return jnp.asarray(bg, jnp.float32)


def check_center(center) -> np.ndarray:
    if is_traced(center):
        raise TypeError("center must be concrete (the views are built in NumPy); got a tracer")
    c = np.asarray(real(center, "center"), np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be a finite 3-vector; got {center!r}")
    return c


def check_near_far(near, far):
    for x, name in ((near, "near"), (far, "far")):
        if np.shape(x) != ():
            raise ValueError(f"{name} must be a number; got shape {list(np.shape(x))}")
    check_range(near, "near", lo=0.0, lo_open=True, meaning="distance to the near plane")
    check_range(far, "far", lo=0.0, lo_open=True, meaning="distance to the far plane")
    if not float(near) < float(far):
        raise ValueError(f"need 0 < near < far; got near={near!r}, far={far!r}")
