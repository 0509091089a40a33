"""Tone-mapped 8-bit PNGs: of rendered images (:func:`write_png`) and of environment maps
(:func:`write_preview`)."""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import numpy as np

from .._files import atomic_path
from ._common import _as_path, _check_real
from .layouts import cube_to_cross
from .maps import _map_arrays

# ---- previews -------------------------------------------------------------------------------


def _srgb_encode(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _preview_image(kind: str, layers: np.ndarray) -> np.ndarray:
    if kind == "cube":
        # GL's faces, laid out unflipped, show the cube from outside (text reads mirrored);
        # the mirrored cross shows it as seen from the centre, like the lat-long preview.
        return cube_to_cross(layers, "horizontal")[:, ::-1]
    if kind == "dual_paraboloid":
        return np.concatenate([layers[0], layers[1]], axis=1)
    return layers[0]


def write_preview(path, envmap, *, exposure: float = 0.0, gamma="srgb") -> Path:
    """Write an 8-bit PNG preview of any map (cubes as a horizontal cross seen from the centre,
    i.e. the ``cube_hcross`` file layout mirrored left-right so that the scene reads as it
    does in a lat-long preview; paraboloid halves side by side, front on the left).

    ``exposure`` in stops (values are scaled by ``2 ** exposure``, then clipped to [0, 1]);
    ``gamma``: "srgb" (the sRGB transfer curve) or a positive number ``g`` (``x ** (1/g)``;
    1 for linear).  1 channel is written grey, 3 or 4 as RGB (alpha is dropped).
    """
    kind, layers, _ = _map_arrays(envmap)
    return write_png(path, _preview_image(kind, layers), exposure=exposure, gamma=gamma)


def write_png(path, image, *, exposure: float = 0.0, gamma="srgb") -> Path:
    """Write a linear image ``[H, W]`` or ``[H, W, C]`` (C = 1, 3 or 4; e.g. what
    :func:`fresnelfit.render.render` returns, row 0 at the top) as a tone-mapped 8-bit PNG.

    ``exposure`` in stops (values are scaled by ``2 ** exposure``, then clipped to [0, 1]);
    ``gamma``: "srgb" (the sRGB transfer curve) or a positive number ``g`` (``x ** (1/g)``;
    1 for linear).  1 channel is written grey, 3 or 4 as RGB (alpha is dropped); NaN is
    written black.  Values are linear radiance whatever the dtype (an integer image is not
    taken as 8-bit pixels).  The file is written under a temporary name and renamed.
    """
    path = _as_path(path)
    if isinstance(exposure, bool | np.bool_) or not isinstance(exposure, numbers.Real):
        raise TypeError(f"exposure must be a number of stops; got {exposure!r}")
    exposure = _check_real(exposure, "exposure")
    if abs(exposure) > 1000:  # 2 ** 1024 overflows a float64
        raise ValueError(f"exposure must be within +-1000 stops; got {exposure!r}")
    if not (
        (isinstance(gamma, str) and gamma == "srgb")
        or (
            isinstance(gamma, numbers.Real)
            and not isinstance(gamma, bool | np.bool_)
            and math.isfinite(gamma)
            and gamma > 0
        )
    ):
        raise ValueError(f"gamma must be 'srgb' or a positive number; got {gamma!r}")
    if path.suffix.lower() != ".png":
        raise ValueError(f"cannot write {path}: a PNG is a .png file; got {path.suffix!r}")
    image = np.asarray(image)
    if image.dtype == object or not (
        np.issubdtype(image.dtype, np.floating) or np.issubdtype(image.dtype, np.integer)
    ):
        raise TypeError(f"image must hold real numbers; got dtype {image.dtype}")
    image = image.astype(np.float64)
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or min(image.shape[:2]) < 1:
        raise ValueError(f"image must have shape [H, W] or [H, W, C]; got {image.shape}")
    c = image.shape[-1]
    if c not in (1, 3, 4):
        raise ValueError(f"a PNG needs 1, 3 or 4 channels; got {c}")
    image = image[..., :3] if c >= 3 else image[..., 0]
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.clip(np.nan_to_num(image * 2.0**exposure, nan=0.0), 0.0, 1.0)
        x = _srgb_encode(x) if gamma == "srgb" else np.power(x, 1.0 / gamma)
    pixels = np.round(x * 255).astype(np.uint8)
    from PIL import Image

    img = Image.fromarray(pixels)  # uint8 [H, W] -> L, [H, W, 3] -> RGB
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
    return path
