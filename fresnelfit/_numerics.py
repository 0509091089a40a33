"""Numerical helpers shared by every module: dtype policy and gradient-safe primitives.

The rule followed everywhere in fresnelfit: sanitise the *input* of a square root or a division
before evaluating it (the "double where" pattern), so that neither the value nor the gradient of
an unused branch is NaN or infinite.  Masking a NaN afterwards with ``jnp.where`` is not enough,
because reverse-mode AD multiplies the (zero) cotangent of the unused branch by its (infinite)
local derivative, and 0 * inf = NaN.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["as_float", "float_dtype", "safe_div", "safe_sqrt", "tiny"]


def float_dtype(*xs) -> np.dtype:
    """The floating dtype fresnelfit computes in for these inputs.

    float64 if any input is a float64 array and 64-bit mode is enabled (``jax_enable_x64``),
    float32 otherwise.  Python scalars (also once JAX has wrapped or traced them as weakly typed
    values) and integer arrays never promote: float32 is the default, under ``jit`` too.
    """
    wide = False
    for x in xs:
        dt = getattr(x, "dtype", None)
        if getattr(x, "weak_type", False):  # a Python scalar that JAX has wrapped or traced
            continue
        if dt is not None and np.issubdtype(dt, np.floating) and np.dtype(dt).itemsize > 4:
            wide = True
    return jax.dtypes.canonicalize_dtype(np.float64 if wide else np.float32)


def as_float(x, dtype) -> jax.Array:
    """``x`` as a JAX array of the floating ``dtype`` (no copy when it already is one)."""
    return jnp.asarray(x, dtype=dtype)


def tiny(dtype) -> float:
    """The smallest positive normal number of ``dtype``."""
    return float(jnp.finfo(dtype).tiny)


@jax.custom_jvp
def safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(max(x, 0))`` with a finite derivative everywhere.

    The value is exact (``safe_sqrt(0) == 0``); the derivative is ``1 / (2 sqrt(max(x, tiny)))``,
    which equals the true derivative for every normal positive ``x`` and is large but finite at
    and below zero.  Callers that mask the ``x <= 0`` region with ``jnp.where`` therefore get
    exactly zero gradient from it, never NaN.
    """
    return jnp.sqrt(jnp.maximum(x, 0))


@safe_sqrt.defjvp
def _safe_sqrt_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    root = jnp.sqrt(jnp.maximum(x, tiny(x.dtype)))
    return jnp.sqrt(jnp.maximum(x, 0)), dx * (0.5 / root)


def safe_div(num: jax.Array, den: jax.Array, fill=0.0) -> jax.Array:
    """``num / den`` where ``den != 0`` and ``fill`` elsewhere, with finite gradients."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1), fill)
