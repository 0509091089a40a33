"""Exact per-texel solid angles (float64 NumPy, cached by resolution).

Every parameterization integrates its own solid-angle density over each texel's footprint:

* lat-long: ``(2 pi / W) (cos theta_i - cos theta_{i+1})`` (closed form);
* cube faces: ``F(x1, y1) - F(x0, y1) - F(x1, y0) + F(x0, y0)`` with
  ``F(x, y) = atan2(x y, sqrt(x^2 + y^2 + 1))``, the solid angle of the face rectangle
  ``[0, x] x [0, y]`` seen from the cube's centre (closed form);
* disk maps (sphere map, hemisphere, paraboloid halves): the density depends only on the disk
  radius ``rho``, so the solid angle of ``[0, X] x [0, Y]`` clipped to the unit disk is
  ``int dphi h(rho_max(phi))`` with the radial cumulative ``h(rho) = int_0^rho density r dr``
  in closed form.  The azimuthal integral is split where ``rho_max`` switches between the
  rectangle's sides and the unit circle, and each smooth piece is integrated with 48-point
  Gauss-Legendre quadrature (accurate to ~1e-15).  Texels outside the disk get 0.

Texel values come from corner values by inclusion-exclusion, so the solid angles of a level sum
exactly (to rounding) to those of the level below: mip chains preserve integrals.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

__all__ = ["cube_face", "disk", "latlong"]

_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(48)


@functools.cache
def latlong(height: int, width: int) -> np.ndarray:
    theta = np.pi * np.arange(height + 1) / height
    band = (2 * np.pi / width) * (np.cos(theta[:-1]) - np.cos(theta[1:]))
    return np.broadcast_to(band[:, None], (height, width)).copy()


@functools.cache
def cube_face(n: int) -> np.ndarray:
    x = np.linspace(-1.0, 1.0, n + 1)
    xx, yy = np.meshgrid(x, x, indexing="xy")  # [rows (y), cols (x)]
    f = np.arctan2(xx * yy, np.sqrt(xx * xx + yy * yy + 1))
    return f[1:, 1:] - f[:-1, 1:] - f[1:, :-1] + f[:-1, :-1]


def _integrate(fn: Callable[[np.ndarray], np.ndarray], a: np.ndarray, b: np.ndarray):
    """Gauss-Legendre integral of ``fn`` over [a, b] (elementwise arrays of intervals)."""
    half = 0.5 * (b - a)
    mid = 0.5 * (b + a)
    phi = mid[..., None] + half[..., None] * _NODES
    return half * np.sum(_WEIGHTS * fn(phi), axis=-1)


def _quadrant(x: np.ndarray, y: np.ndarray, h: Callable) -> np.ndarray:
    """Solid angle of ``[0, x] x [0, y]`` intersected with the unit disk, for ``x, y >= 0``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    phi_c = np.arctan2(y, x)
    phi_1 = np.minimum(phi_c, np.arccos(np.minimum(x, 1.0)))  # side x = X, inside the disk
    phi_2 = np.maximum(phi_c, np.arcsin(np.minimum(y, 1.0)))  # side y = Y, inside the disk
    with np.errstate(divide="ignore", invalid="ignore"):
        side_x = _integrate(lambda p: h(x[..., None] / np.cos(p)), np.zeros_like(phi_1), phi_1)
        side_y = _integrate(
            lambda p: h(y[..., None] / np.sin(p)), phi_2, np.full_like(phi_2, np.pi / 2)
        )
    side_x = np.where(phi_1 > 0, side_x, 0.0)
    side_y = np.where(phi_2 < np.pi / 2, side_y, 0.0)
    out = side_x + side_y + (phi_2 - phi_1) * h(np.float64(1.0))
    return np.where((x > 0) & (y > 0), out, 0.0)


@functools.cache
def disk(n: int, kind: str) -> np.ndarray:
    """Solid angles of an ``n x n`` image covering the square ``[-1, 1]^2`` of disk coordinates.

    ``kind`` picks the radial cumulative ``h``: ``"paraboloid"`` (density ``4 / (1 + rho^2)^2``,
    ``h = 2 rho^2 / (1 + rho^2)``), ``"sphere"`` (GL sphere map, density 4, ``h = 2 rho^2``) or
    ``"equidistant"`` (``theta = rho pi / 2``, ``h = 1 - cos(pi rho / 2)``).
    """
    h = {
        "paraboloid": lambda r: 2 * r * r / (1 + r * r),
        "sphere": lambda r: 2 * r * r,
        "equidistant": lambda r: 1 - np.cos(0.5 * np.pi * r),
    }[kind]
    c = np.linspace(-1.0, 1.0, n + 1)
    xx, yy = np.meshgrid(c, c, indexing="xy")
    g = np.sign(xx) * np.sign(yy) * _quadrant(np.abs(xx), np.abs(yy), h)
    # Texels wholly outside the disk come out as +-1e-16 rounding noise: clamp them to 0.
    return np.maximum(g[1:, 1:] - g[:-1, 1:] - g[1:, :-1] + g[:-1, :-1], 0.0)
