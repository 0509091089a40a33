"""Argument checks at the public boundary.

Checks run only on concrete values (NumPy arrays, Python numbers, JAX arrays outside a trace).
Under ``jit``, ``vmap`` or ``grad`` the arguments are tracers and these checks are skipped; each
public function documents what it returns for invalid traced values instead.
"""

from __future__ import annotations

import os

import jax
import numpy as np

__all__ = [
    "RequestTooLargeError",
    "check_directions",
    "check_finite_array",
    "check_memory",
    "check_range",
    "check_resolution",
    "format_bytes",
    "is_traced",
    "memory_limit",
]


class RequestTooLargeError(ValueError):
    """A request whose estimated memory exceeds what this machine has, refused before allocating."""


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units: ``"35.5 PiB"``, ``"512 MiB"``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def memory_limit() -> int:
    """The most memory one request may plan to use, in bytes.

    The machine's physical memory, or ``FRESNELFIT_MEMORY_LIMIT`` (bytes) when that is set: a
    request estimated above it is refused with :class:`RequestTooLargeError` instead of failing
    half-way with a ``MemoryError`` or an XLA ``RESOURCE_EXHAUSTED``.  A value that is not a
    finite number of at least 1 byte (``inf``, ``nan``, ``0``, ``-5``) is a ``ValueError``.
    """
    import math

    env = os.environ.get("FRESNELFIT_MEMORY_LIMIT")
    if env:
        try:
            value = float(env)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value >= 1):  # inf, 1e400, nan, 0, negative
            raise ValueError(
                f"FRESNELFIT_MEMORY_LIMIT must be a positive number of bytes; got {env!r}"
            )
        return int(value)
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # not POSIX: no limit we can know
        return 2**62


def check_memory(nbytes: float, what: str, *, hint: str = "") -> None:
    """Refuse ``what`` (a short description) when its estimated ``nbytes`` cannot fit.

    Call it with an estimate of the largest working set before allocating anything.
    """
    limit = memory_limit()
    if not nbytes <= limit:  # also catches NaN and inf estimates
        raise RequestTooLargeError(
            f"{what} needs about {format_bytes(float(nbytes))}, more than the "
            f"{format_bytes(limit)} of memory available{f'; {hint}' if hint else ''}"
        )


def is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def check_resolution(resolution, name: str = "shape") -> tuple[int, int]:
    """An image shape ``(height, width)``: two positive integers (not bools), as a tuple
    (``ValueError`` naming ``name`` otherwise)."""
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
            f"{name} must be (height, width), two positive integers; got {resolution!r}"
        )
    return int(resolution[0]), int(resolution[1])


def check_directions(x, name: str = "directions", *, unit_tol: float | None = None) -> None:
    """Raise unless a concrete ``x`` has shape ``[..., 3]`` of finite, non-zero vectors.

    With ``unit_tol``, the vectors must also be unit length to within that (for functions whose
    formulas assume unit input and do not normalize); without it any non-zero length is accepted
    (for functions that normalize).  Skipped under a trace, like every check here.
    """
    shape = np.shape(x)
    if len(shape) < 1 or shape[-1] != 3:
        raise ValueError(f"{name} must have shape [..., 3]; got {tuple(shape)}")
    if is_traced(x):
        return
    a = np.asarray(x)
    if a.dtype == object or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be real vectors; got dtype {a.dtype}")
    norms = np.linalg.norm(a.astype(np.float64), axis=-1)
    bad = ~np.isfinite(norms)
    if bad.any():
        raise ValueError(f"{name} must be finite; got NaN or Inf{_where(bad)}")
    bad = norms == 0
    if bad.any():
        raise ValueError(f"{name} must be non-zero vectors; got a zero vector{_where(bad)}")
    if unit_tol is not None:
        bad = np.abs(norms - 1) > unit_tol
        if bad.any():
            raise ValueError(
                f"{name} must be unit vectors (|d| = 1 within {unit_tol:g}); got "
                f"|d| = {float(norms[bad].flat[0]):.9g}{_where(bad)}"
            )


def check_finite_array(a, message: str, *, index: str = "index") -> None:
    """Raise ``ValueError`` if the concrete array ``a`` holds NaN or Inf.

    The message is ``message`` followed by how many values are bad and where the first one is
    (``index`` names the axes, e.g. ``"(row, column, channel)"``).  Skipped under a trace.
    """
    if is_traced(a):
        return
    bad = ~np.isfinite(np.asarray(a))
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{message}; got NaN or Inf in {int(bad.sum())} of {bad.size} values (first at "
            f"{index} {first})"
        )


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
