"""What the :mod:`fresnelfit.io` modules share: the warnings they issue and their argument
checks (paths, images, choices, numbers, rotations)."""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

import numpy as np

from .._validate import is_traced

# ---- warnings -------------------------------------------------------------------------------


class EnvmapIOWarning(UserWarning):
    """Base class of the warnings :mod:`fresnelfit.io` issues."""


class NegativeRadianceWarning(EnvmapIOWarning):
    """A map read from a file holds negative values (kept as they are)."""


class NonFinitePixelsWarning(EnvmapIOWarning):
    """NaN or Inf pixels were replaced with 0 (``nonfinite="clean"``)."""


class LayoutWarning(EnvmapIOWarning):
    """An explicit ``layout`` contradicts what the file's header declares."""


# ---- argument checks ------------------------------------------------------------------------


def _as_path(path, name: str = "path") -> Path:
    if isinstance(path, bytes) or not isinstance(path, str | os.PathLike):
        raise TypeError(f"{name} must be a str or os.PathLike; got {type(path).__name__}")
    p = Path(path)
    if not str(p) or str(p) == ".":
        raise ValueError(f"{name} must name a file; got {str(path)!r}")
    if "\0" in str(p):
        raise ValueError(f"{name} must not contain a NUL character; got {str(path)!r}")
    return p


def _as_float_image(image, name: str, *, ndim: tuple[int, ...] = (3,)) -> np.ndarray:
    if is_traced(image):
        raise TypeError(
            f"{name} must be a concrete array; files cannot be read or written inside jit, vmap "
            "or grad"
        )
    try:
        a = np.asarray(image)
    except (TypeError, ValueError) as e:
        raise TypeError(
            f"{name} must be an array of real numbers; got {type(image).__name__} ({e})"
        ) from None
    if a.dtype == object or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be an array of real numbers; got dtype {a.dtype}")
    if a.ndim not in ndim:
        want = " or ".join(f"{n}-D" for n in ndim)
        raise ValueError(f"{name} must be {want} (channels last); got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} must not be empty; got shape {a.shape}")
    return a


def _check_choice(value, name: str, choices) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}; got {value!r}")


def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def _check_real(x, name: str) -> float:
    """A finite real number (Python or NumPy scalar, not bool)."""
    if isinstance(x, bool | np.bool_) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a real number; got {x!r}")
    if not math.isfinite(float(x)):
        raise ValueError(f"{name} must be finite; got {x!r}")
    return float(x)


def _check_rotation(rotation, where: str = "rotation") -> np.ndarray:
    """A proper 3x3 rotation as float32, checked as fresnelfit.envmap's maps check theirs
    (orthonormal to 1e-4, determinant +1), so every rotation written reads back."""
    try:
        r = np.asarray(rotation, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{where} must be a 3x3 matrix of real numbers; got {rotation!r}") from None
    if r.shape != (3, 3):
        raise ValueError(f"{where} must be a 3x3 matrix; got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{where} must be finite; got {r.tolist()}")
    err = float(np.max(np.abs(r @ r.T - np.eye(3))))
    if err > 1e-4 or np.linalg.det(r) < 0:
        raise ValueError(
            f"{where} must be a proper rotation matrix (orthonormal, determinant +1); got "
            f"|R R^T - I| = {err:.2g}, det = {np.linalg.det(r):.3g}"
        )
    return r.astype(np.float32)


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise ValueError(f"{path}: not a file")
