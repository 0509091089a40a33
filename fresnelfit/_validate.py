"""Argument checks at the public boundary.

Checks run only on concrete values (NumPy arrays, Python numbers, JAX arrays outside a trace).
Under ``jit``, ``vmap`` or ``grad`` the arguments are tracers and these checks are skipped; each
public function documents what it returns for invalid traced values instead.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["check_range", "check_resolution", "is_traced"]


def is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def check_resolution(resolution) -> tuple[int, int]:
    """An image size ``(height, width)``: two positive integers (not bools), as a tuple."""
    ok = (
        isinstance(resolution, tuple | list)
        and len(resolution) == 2
        and all(
            isinstance(n, int | np.integer) and not isinstance(n, bool) and n >= 1
            for n in resolution
        )
    )
    if not ok:
        raise ValueError(
            f"resolution must be (height, width), two positive integers; got {resolution!r}"
        )
    return int(resolution[0]), int(resolution[1])


def _where(bad: np.ndarray) -> str:
    if bad.ndim == 0:
        return ""
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    return f" (first at index {idx}, {int(bad.sum())} of {bad.size} values)"


def check_range(
    x,
    name: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    tol: float = 0.0,
    meaning: str = "",
) -> None:
    """Raise ``ValueError`` if a concrete ``x`` is non-finite or outside ``[lo, hi]``.

    ``lo_open``/``hi_open`` make that end exclusive; ``tol`` widens a closed end to absorb
    rounding (for example a cosine computed as a dot product that comes out as 1 + 1e-7).
    ``meaning`` is a short description of the argument for the message.
    """
    if is_traced(x):
        return
    a = np.asarray(x)
    if a.dtype == object or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be a real number or array of real numbers; got {a.dtype}")
    if a.size == 0:
        return
    what = f"{name}{f' ({meaning})' if meaning else ''}"
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"{what} must be finite; got NaN or Inf{_where(bad)}")
    interval = (
        f"{'(' if lo_open or lo is None else '['}{'-inf' if lo is None else f'{lo:g}'}, "
        f"{'inf' if hi is None else f'{hi:g}'}{')' if hi_open or hi is None else ']'}"
    )
    if lo is not None:
        bad = a <= lo if lo_open else a < lo - tol
        if bad.any():
            raise ValueError(
                f"{what} must be in {interval}; got {float(a[bad].flat[0]):.9g}{_where(bad)}"
            )
    if hi is not None:
        bad = a >= hi if hi_open else a > hi + tol
        if bad.any():
            raise ValueError(
                f"{what} must be in {interval}; got {float(a[bad].flat[0]):.9g}{_where(bad)}"
            )
