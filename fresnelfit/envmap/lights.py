"""Reflection maps as lights: disk and rectangle lights drawn into black maps of any kind.

A light is a region of directions of constant radiance.  Each texel receives the light's
radiance times the fraction of its footprint the light covers, estimated from ``k x k``
stratified sub-texel directions and then rescaled so that the map's total power
``sum_texels Omega L`` equals the light's exact power ``radiance * Omega_light``.  A light
smaller than every sub-sample lands whole in the texel of its centre.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from .._validate import check_memory
from ._base import AbstractEnvMap
from .convert import _LAYERS, _build, _shape, map_class

__all__ = ["DiskLight", "RectLight", "draw_lights"]


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise ValueError(f"{name} must be a finite non-zero 3-vector; got {v!r}")
    return a / np.linalg.norm(a)


def _radiance(v) -> np.ndarray:
    a = np.atleast_1d(np.asarray(v, dtype=np.float64))
    if a.ndim != 1 or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"radiance must be finite and >= 0 (one value per channel); got {v!r}")
    return a


@dataclasses.dataclass(frozen=True)
class DiskLight:
    """A spherical cap: all directions within ``angular_radius`` (radians) of ``direction``."""

    direction: Sequence[float]
    angular_radius: float
    radiance: float | Sequence[float]

    def __post_init__(self):
        _unit(self.direction, "direction")
        _radiance(self.radiance)
        if not (0 < self.angular_radius < math.pi):
            raise ValueError(f"angular_radius must be in (0, pi); got {self.angular_radius!r}")

    @property
    def solid_angle(self) -> float:
        return 2 * math.pi * (1 - math.cos(self.angular_radius))

    def covers(self, d: np.ndarray) -> np.ndarray:
        return d @ _unit(self.direction, "direction") >= math.cos(self.angular_radius)

    def samples(self, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """``n x n`` stratified directions uniform in solid angle over the cap, and weights."""
        u = (np.arange(n) + 0.5) / n
        cos_t = 1 - np.outer(u, np.ones(n)) * (1 - math.cos(self.angular_radius))
        phi = 2 * math.pi * np.outer(np.ones(n), u)
        sin_t = np.sqrt(np.maximum(0.0, 1 - cos_t**2))
        c = _unit(self.direction, "direction")
        a = np.cross(c, [1.0, 0, 0] if abs(c[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(c, a)
        d = (
            cos_t[..., None] * c
            + (sin_t * np.cos(phi))[..., None] * a
            + (sin_t * np.sin(phi))[..., None] * b
        )
        return d.reshape(-1, 3), np.ones(n * n)


@dataclasses.dataclass(frozen=True)
class RectLight:
    """A rectangle seen from the centre: directions ``d`` with ``c . d > 0`` whose gnomonic
    projection onto the plane tangent at ``center`` lies within ``|u . d| <= tan(half_width)
    (c . d)`` and ``|v . d| <= tan(half_height) (c . d)``, where ``u`` is ``right`` made
    orthogonal to ``center`` and ``v = c x u``.  Its solid angle is
    ``4 atan(X Y / sqrt(1 + X^2 + Y^2))`` with ``X, Y`` the tangents."""

    center: Sequence[float]
    right: Sequence[float]
    half_width: float
    half_height: float
    radiance: float | Sequence[float]

    def __post_init__(self):
        c = _unit(self.center, "center")
        r = np.asarray(self.right, np.float64)
        if r.shape != (3,) or np.linalg.norm(r - (r @ c) * c) < 1e-9:
            raise ValueError("right must be a 3-vector not parallel to center")
        _radiance(self.radiance)
        for name in ("half_width", "half_height"):
            if not (0 < getattr(self, name) < math.pi / 2):
                raise ValueError(f"{name} must be in (0, pi/2); got {getattr(self, name)!r}")

    def _frame(self):
        c = _unit(self.center, "center")
        r = np.asarray(self.right, np.float64)
        u = r - (r @ c) * c
        u /= np.linalg.norm(u)
        return c, u, np.cross(c, u)

    @property
    def solid_angle(self) -> float:
        x, y = math.tan(self.half_width), math.tan(self.half_height)
        return 4 * math.atan(x * y / math.sqrt(1 + x * x + y * y))

    def covers(self, d: np.ndarray) -> np.ndarray:
        c, u, v = self._frame()
        cd = d @ c
        return (
            (cd > 0)
            & (np.abs(d @ u) <= math.tan(self.half_width) * cd)
            & (np.abs(d @ v) <= math.tan(self.half_height) * cd)
        )

    def samples(self, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """``n x n`` stratified directions over the rectangle and their solid-angle weights."""
        c, u, v = self._frame()
        g = ((np.arange(n) + 0.5) / n) * 2 - 1
        x = np.outer(np.ones(n), g) * math.tan(self.half_width)
        y = np.outer(g, np.ones(n)) * math.tan(self.half_height)
        p = c + x[..., None] * u + y[..., None] * v
        r2 = 1 + x * x + y * y
        return (p / np.sqrt(r2)[..., None]).reshape(-1, 3), (r2**-1.5).reshape(-1)


def draw_lights(
    kind, resolution, lights: Sequence[DiskLight | RectLight], *, supersample: int = 4
) -> AbstractEnvMap:
    """A black map of ``kind`` with ``lights`` drawn into it (radiances add where they overlap).

    Every light's total power in the map is exact (see the module docstring; for a hemisphere
    map, the part of the light above the horizon).  All lights must have the same number of
    channels.
    """
    cls = map_class(kind)
    if not lights:
        raise ValueError("lights must hold at least one DiskLight or RectLight")
    for light in lights:
        if not isinstance(light, DiskLight | RectLight):
            raise TypeError(f"lights must be DiskLight or RectLight; got {type(light).__name__}")
    channels = {_radiance(light.radiance).shape[0] for light in lights}
    if len(channels) != 1:
        raise ValueError(f"all lights need the same number of channels; got {sorted(channels)}")
    if not isinstance(supersample, int) or supersample < 1:
        raise ValueError(f"supersample must be a positive integer; got {supersample!r}")
    (c,) = channels
    h, w = _shape(cls, resolution)
    n_layers, k = _LAYERS.get(cls, 1), supersample
    # Held at once: the sub-texel directions (float32 and float64 copies, 3 each) and, per
    # light, its coverage test on them (a few float64 temporaries of the same count), then the
    # float64 map of C channels.
    check_memory(
        n_layers * h * w * (k * k * 8 * (3 + 3 + 4) + 8 * (c + 4)),
        f"drawing lights into a {kind!s} map of resolution {resolution!r} (supersample {k})",
        hint="lower the resolution or supersample",
    )
    grid = getattr(kind, "convention", None) if isinstance(kind, AbstractEnvMap) else None
    template = _build(cls, jnp.zeros((n_layers, h, w, 1), jnp.float32), None, convention=grid)
    s, t, layer = template._grid(0, k)
    sub = np.asarray(template.from_texcoords(s, t, layer), np.float64).reshape(
        n_layers, h, k, w, k, 3
    )
    omega = np.asarray(template._solid_angles(h, w), np.float64)  # [L, H, W] of its grid
    total = np.zeros((n_layers, h, w, c))
    for light in lights:
        cover = light.covers(sub).mean(axis=(2, 4)) * (omega > 0)
        power = float(np.sum(cover * omega))
        if power == 0:  # smaller than a sub-sample: the texel of its centre takes it all
            centre = light.direction if isinstance(light, DiskLight) else light.center
            # (the texel whose centre is nearest the light's: any grid, poles and seams too)
            centres = np.asarray(template.texel_directions(), np.float64)
            near = np.argmax(np.where(omega > 0, centres @ np.asarray(centre, np.float64), -2))
            cover = np.zeros_like(omega)
            cover.flat[near] = 1.0
            power = float(omega.flat[near])
        # Exact total power: the light's solid angle, times the fraction of it inside the
        # map's domain (all of it, except below a hemisphere map's horizon).
        inside = 1.0
        if cls.kind == "hemisphere":
            d, wts = light.samples()
            inside = float(np.sum(wts * (d[:, 1] >= 0)) / np.sum(wts))
        cover *= light.solid_angle * inside / power
        total += cover[..., None] * _radiance(light.radiance)
    return _build(cls, jnp.asarray(total, jnp.float32), None, convention=grid)
