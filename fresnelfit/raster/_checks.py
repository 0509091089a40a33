"""The rasterizer's argument checks (shared with :func:`~fresnelfit.raster.interpolate`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .._validate import check_resolution, is_traced


def _real_array(x, name: str):
    """``x`` as an array of real numbers (a JAX array as given, anything else as NumPy, not yet
    converted to JAX's dtype), or ``TypeError`` naming ``name``."""
    if isinstance(x, jax.Array):
        a = x
    else:
        try:
            a = np.asarray(x)
        except (TypeError, ValueError) as err:  # ragged lists
            raise TypeError(f"{name} must be an array of real numbers; got {x!r:.80}") from err
    if a.dtype == np.bool_ or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be an array of real numbers; got {x!r:.80}")
    return a


def _first_bad_row(bad: np.ndarray) -> str:
    rows = np.nonzero(bad)[0]
    return f"{len(rows)} of {len(bad)} rows (first: row {int(rows[0])})"


def _check_finite_rows(a, name: str) -> None:
    """A concrete ``a`` ``[N, ...]`` finite, and within the range of the dtype JAX stores it in
    (a float64 value beyond float32's range would become inf).  NumPy throughout: it stays
    concrete inside a caller's ``jit``."""
    if is_traced(a):
        return
    v = np.asarray(a)
    if np.issubdtype(v.dtype, np.integer):
        return
    stored = jax.dtypes.canonicalize_dtype(v.dtype)
    with np.errstate(invalid="ignore"):
        bad = ~np.all(np.isfinite(v).reshape(len(v), -1), axis=1)
        if bad.any():
            raise ValueError(f"{name} must be finite; {_first_bad_row(bad)} hold NaN or Inf")
        big = float(np.finfo(stored).max)
        bad = ~np.all((np.abs(v) <= big).reshape(len(v), -1), axis=1)
    if bad.any():
        raise ValueError(
            f"{name} must lie within {np.dtype(stored).name}'s range (+-{big:.3g}), the dtype "
            f"computed in; {_first_bad_row(bad)} do not: rescale or enable jax_enable_x64"
        )


def _check_capacity(value, name: str, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < lo:
        what = "a positive int" if lo == 1 else f"an int >= {lo}"
        raise ValueError(f"{name} must be {what}; got {value!r}")
    return int(value)


def _check_faces(faces, n: int, what: str) -> jax.Array:
    """Integer faces ``[F, 3]``, ``F >= 1``, indices (concrete) in ``[0, n)``, as int32."""
    if isinstance(faces, jax.Array):
        f = faces
    else:
        try:
            f = np.asarray(faces)
        except (TypeError, ValueError) as err:  # ragged lists
            raise TypeError(f"faces must be an integer array [F, 3]; got {faces!r:.80}") from err
    if f.dtype == np.bool_ or not np.issubdtype(f.dtype, np.integer):
        raise TypeError(f"faces must hold integers (vertex indices); got {f.dtype}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must have shape [F, 3] (triangles); got {tuple(f.shape)}")
    if f.shape[0] == 0:
        raise ValueError("faces must not be empty; got shape (0, 3)")
    if not is_traced(f):
        fa = np.asarray(f)  # NumPy: concrete even inside a caller's jit
        if fa.min() < 0 or fa.max() >= n:
            i, k = (int(a) for a in np.argwhere((fa < 0) | (fa >= n))[0])
            raise ValueError(
                f"faces must index {what}, in [0, {n - 1}]; got faces[{i}, {k}] = {int(fa[i, k])}"
            )
    return jnp.asarray(f, jnp.int32)


def _check_inputs(clip_positions, faces, shape, clip_distance):
    shape = check_resolution(shape)
    pos = _real_array(clip_positions, "clip_positions")
    if pos.ndim != 2 or pos.shape[1] != 4:
        raise ValueError(f"clip_positions must have shape [V, 4]; got {tuple(pos.shape)}")
    if not np.issubdtype(pos.dtype, np.floating):
        raise TypeError(f"clip_positions must be floating point; got {pos.dtype}")
    n = pos.shape[0]
    if n == 0:
        raise ValueError("clip_positions must not be empty; got 0 vertices")
    f = _check_faces(faces, n, "the vertices of clip_positions")
    _check_finite_rows(pos, "clip_positions")
    if clip_distance is not None:
        cd = _real_array(clip_distance, "clip_distance")
        if cd.shape != (n,):
            raise ValueError(
                f"clip_distance must have shape [V] = [{n}] (one value per vertex); got "
                f"{tuple(cd.shape)}"
            )
        _check_finite_rows(cd, "clip_distance")
        clip_distance = jnp.asarray(cd)
    return jnp.asarray(pos), f, shape, clip_distance
