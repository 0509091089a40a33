"""Stage 2, shade: a shader evaluated at every sample of :class:`ViewSamples`."""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .. import lighting
from .._validate import is_traced
from ..shading import AbstractShader
from .samples import ViewSamples
from .scene import default_shader


class Shaded(eqx.Module):
    """The shader's radiance at every sample, ``colour`` ``[*S, C]``, beside the samples it
    was shaded at and the ``shader`` (a pytree field: an environment shader's leaves stay
    leaves).  Made by :func:`shade`, resolved into an image by
    :func:`~fresnelfit.render.resolve`."""

    samples: ViewSamples
    colour: Float[Array, "*S C"]
    shader: Any

    @property
    def fresnel(self) -> Float[Array, "*S c"] | None:
        """The shader's Fresnel term at every sample where it has one (an environment
        shader's :meth:`~fresnelfit.shading.AbstractShader.buffers`), else None: computed
        when asked (``resolve(..., buffers=True)``), so an image alone never pays for it."""
        buffers = getattr(self.shader, "buffers", None)
        if buffers is None or self.samples.normal is None:
            return None
        f = buffers(self.samples.view, self.samples.normal).fresnel
        return jnp.broadcast_to(f, (*self.colour.shape[:-1], f.shape[-1]))


def _shader_name(shader) -> str:
    if shader is default_shader:
        return "the default shader (the scene's attributes)"
    name = getattr(shader, "__qualname__", None) or type(shader).__name__
    return f"shader {name!r}"


def _check_colour(shader, colour, shape: tuple[int, ...]) -> jax.Array:
    """The shader's output, checked: a floating ``[*S, C]`` array with ``C >= 1``."""
    name = _shader_name(shader)
    want = ", ".join(str(n) for n in shape)
    axes = {1: "[N, C]", 2: "[H, W, C]"}.get(len(shape), "[..., C]")
    try:
        out = colour if isinstance(colour, jax.Array) else jnp.asarray(colour)
    except (TypeError, ValueError) as err:
        raise TypeError(
            f"{name} must return an array of shape {axes} = [{want}, C]; got "
            f"{type(colour).__name__}"
        ) from err
    if out.shape[:-1] != tuple(shape) or out.ndim != len(shape) + 1 or out.shape[-1] < 1:
        raise ValueError(
            f"{name} must return shape {axes} = [{want}, C] with C >= 1 channels (the "
            f"inputs are per-sample arrays of shape [{want}, ...]); got {list(out.shape)}"
        )
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise TypeError(f"{name} must return floating-point colours; got dtype {out.dtype}")
    return out


def shade(samples: ViewSamples, shader) -> Shaded:
    """Stage 2: ``shader(samples.inputs)`` at every sample (:mod:`fresnelfit.shading`'s
    protocol), checked to be a floating ``[*S, C]`` array.  Differentiable in the shader's
    leaves.

    **Raises** ``TypeError`` for samples that are not :class:`ViewSamples` or an output that
    is not a floating array; ``ValueError`` (naming the shader and the expected shape) for an
    output of another shape.
    """
    if not isinstance(samples, ViewSamples):
        raise TypeError(
            f"samples must be fresnelfit.render.ViewSamples; got {type(samples).__name__}"
        )
    shape = samples.view.shape[:-1]
    colour = _check_colour(shader, shader(samples.inputs), shape)
    return Shaded(samples, colour, shader)


def reflections(normal, view) -> np.ndarray:
    """``reflect(v, n) = 2 (n . v) n - v`` of unit ``normal`` and ``view`` ``[*S, 3]``, in
    float64 NumPy, stored float32: the directions a table is made at (eager JAX would compile
    each operation; a table needs the directions, not the shader's rounding of them)."""
    n, v = (np.asarray(x, np.float64) for x in (normal, view))
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return (2 * np.sum(n * v, axis=-1, keepdims=True) * n - v).astype(np.float32)


def spectral_pays(shader) -> bool:
    """Whether :func:`spectral_shader` applies to ``shader``: an environment shader with
    :class:`~fresnelfit.lighting.ExactPhong` (``tables`` on) and a concrete exponent whose
    frequency-space table the map is large enough for (the rule a fit follows), none of its
    leaves traced (under ``jit`` or ``grad`` the sum over every texel stays: a table's
    directions and texels are constants)."""
    env = getattr(shader, "environment", None)
    if not isinstance(shader, AbstractShader) or not isinstance(env, lighting.Environment):
        return False
    s, strategy = shader.material.exponent, env.specular_strategy
    if s is None or not isinstance(strategy, lighting.ExactPhong) or not strategy.tables:
        return False
    if env.specular_state is not None or np.ndim(s) != 0:  # tabulated already; per channel
        return False
    if any(is_traced(x) for x in jax.tree.leaves(shader)):
        return False
    s = float(s)
    return lighting._spectral_bands(env.map, (s, s)) is not None


def spectral_shader(shader, samples: ViewSamples):
    """``shader`` (one :func:`spectral_pays` accepts) with its environment tabulated in
    frequency space at the reflection directions of the concrete ``samples``, for its own
    exponent (:meth:`~fresnelfit.lighting.Environment.with_lookups`)."""
    s = float(shader.material.exponent)
    r = reflections(samples.normal, samples.view)
    tabulated = shader.environment.with_lookups(r, exponents=(s, s))
    return eqx.tree_at(lambda x: x.environment, shader, tabulated)
