"""Numerical helpers shared by every module: dtype policy and gradient-safe primitives.

The rule followed everywhere in fresnelfit: sanitise the *input* of a square root or a division
before evaluating it (the "double where" pattern), so that neither the value nor the gradient of
an unused branch is NaN or infinite.  Masking a NaN afterwards with ``jnp.where`` is not enough,
because reverse-mode AD multiplies the (zero) cotangent of the unused branch by its (infinite)
local derivative, and 0 * inf = NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from ._validate import check_directions, check_range

__all__ = ["as_float", "elementwise_partials", "float_dtype", "safe_div", "safe_sqrt", "tiny"]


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
    root = jnp.sqrt(jnp.maximum(x, 0))
    # max(root, sqrt(tiny)) = sqrt(max(x, tiny)): one square root for value and derivative.
    return root, dx * (0.5 / jnp.maximum(root, math.sqrt(tiny(x.dtype))))


def safe_div(num: jax.Array, den: jax.Array, fill=0.0) -> jax.Array:
    """``num / den`` where ``den != 0`` and ``fill`` elsewhere, with finite gradients."""
    # A plain division: under elementwise_partials XLA then fuses value and derivative into one
    # loop (a custom rule that shares the quotient between them makes XLA materialize it).
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, jnp.ones_like(den)), fill)


def elementwise_partials(impl: Callable) -> Callable:
    """Differentiate an elementwise function of broadcasting arrays through its partials.

    ``impl(*args)`` must be elementwise (each output element depends only on the same-index
    elements of the broadcast arguments) and return one array or a tuple of arrays.  The
    returned function has the same value, but its derivative rule computes each partial
    derivative ``d impl / d args[i]`` in forward mode (a JVP with a tangent of ones in argument
    ``i``), once per argument that is actually differentiated, and combines them with the
    incoming tangents.  Under reverse mode JAX then keeps only these partials (one array per
    differentiated argument) instead of every intermediate of ``impl``: on the CPU this fuses
    the whole forward-and-backward computation into one or two loops and brings the cost of
    ``grad`` of a Fresnel function from ~6x to ~1.5x its forward pass.  Higher derivatives,
    ``vmap`` and ``jit`` work as usual.

    The result is jitted, as ``jax.numpy``'s own functions are: called eagerly it runs as one
    compiled program per argument signature (shapes, dtypes) instead of dispatching each of its
    few dozen operations on its own, which in a fresh process means compiling (or loading) each
    of them; inside a caller's ``jit`` it is inlined.
    """
    fn = jax.custom_jvp(impl)

    def rule(primals, tangents):
        out = impl(*primals)
        tangent_out = jax.tree.map(jnp.zeros_like, out)
        for i, t in enumerate(tangents):
            if isinstance(t, SymbolicZero):
                continue
            unit = tuple(
                jnp.ones_like(p) if j == i else jnp.zeros_like(p) for j, p in enumerate(primals)
            )
            partial = jax.jvp(impl, primals, unit)[1]
            tangent_out = jax.tree.map(lambda acc, d, t=t: acc + d * t, tangent_out, partial)
        return out, tangent_out

    fn.defjvp(rule, symbolic_zeros=True)
    return jax.jit(fn)


def safe_normalize(v: jax.Array, fallback=0.0) -> jax.Array:
    """``v / |v|`` along the last axis, ``fallback`` where ``|v|^2`` is not above the dtype's
    smallest normal number (0 vectors), with finite gradients there (double where)."""
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = n2 > tiny(v.dtype)
    return jnp.where(ok, v * jax.lax.rsqrt(jnp.where(ok, n2, jnp.ones_like(n2))), fallback)


def unit(x, name: str) -> jax.Array:
    """``x / |x|`` after checking (when concrete) that ``x`` is ``[..., 3]``, finite and
    non-zero (a ``ValueError`` naming ``name``); 0 for a zero vector under a trace."""
    check_directions(x, name)
    return safe_normalize(as_float(x, float_dtype(x)))


def leaf(x, name: str, **check) -> jax.Array:
    """A float parameter, checked by :func:`~fresnelfit._validate.check_range` with ``check``
    (when concrete), as a JAX array leaf (float32 unless given float64 under x64)."""
    check_range(x, name, **check)
    return as_float(x, float_dtype(x))
