"""Procedural HDR environments with known structure, in any map kind.

* :func:`sky`: an analytic sky (a horizon-to-zenith gradient, a darker ground) with a sun disk
  of exact power (:class:`fresnelfit.envmap.DiskLight`);
* :func:`studio`: rectangular softboxes on black (the lecture's "reflection maps as lights"),
  each of exact power (:class:`fresnelfit.envmap.RectLight`), over a faint ambient floor;
* :func:`checker_room`: an axis-aligned checkerboard on every wall of a room around the origin;
* :func:`sh_field`: a smooth random field from the first few SH bands (positive);
* :func:`room`: a dynamic environment, :func:`data_synth.room` (coloured boxes, emissive
  panels) baked from a point inside it with :func:`fresnelfit.render.render_cube`;
* :func:`probe`: the bundled real probe (Poly Haven's Courtyard, CC0), resampled.

Every function takes a JAX PRNG ``key`` first (where it draws anything), then ``kind`` and
``size`` as :func:`fresnelfit.envmap.from_function` takes them, and returns the map.
"""

from __future__ import annotations

import math
import warnings
from importlib.resources import as_file, files

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from fresnelfit import envmap, sh
from fresnelfit import io as fio

from ._random import numpy_rng

__all__ = ["KINDS", "checker_room", "make", "probe", "room", "sh_field", "sky", "studio"]

#: The environment names :func:`make` (and ``python -m data_synth make``) accepts.
KINDS = ("sky", "studio", "checker_room", "sh_field", "room", "probe")


def _plus(base, layers):
    """``base`` with ``layers`` (an array shaped as its level 0) added to its level 0 (a map
    without mips, as ``from_function`` makes them)."""
    new = jnp.asarray(np.asarray(base.levels[0]) + layers, base.levels[0].dtype)
    return eqx.tree_at(lambda m: m.levels, base, (new,))


def sky(key, kind="cube", size=32, *, sun_elevation=None, sun_radiance=2.0e4):
    """A clear sky with a sun: zenith blue to a bright horizon, a grey ground, and a sun disk
    of 0.27 degrees (the real sun's angular radius) at a random azimuth and ``sun_elevation``
    (radians; random in [0.1, 1.2] when None) with radiance ``sun_radiance``."""
    rng = numpy_rng(key)
    elev = rng.uniform(0.1, 1.2) if sun_elevation is None else float(sun_elevation)
    az = rng.uniform(0, 2 * math.pi)

    def radiance(d):
        y = d[..., 1:2]
        up = jnp.clip(y, 0, 1)
        sky_col = (
            jnp.array([0.25, 0.45, 1.0]) * (0.4 + 0.6 * up)
            + jnp.array([1.0, 0.9, 0.8]) * (1 - up) ** 4
        )
        ground = jnp.array([0.15, 0.14, 0.12]) * jnp.ones_like(y)
        return jnp.where(y >= 0, sky_col, ground)

    base = envmap.from_function(kind, radiance, size, supersample=2)
    direction = (math.cos(elev) * math.sin(az), math.sin(elev), math.cos(elev) * math.cos(az))
    sun = envmap.DiskLight(direction, math.radians(0.27), (sun_radiance,) * 3)
    return _plus(base, _lights(kind, size, [sun]))


def _lights(kind, size, lights):
    return np.asarray(envmap.draw_lights(kind, size, lights).levels[0])


def studio(key, kind="cube", size=32, *, boxes=3, radiance=40.0, ambient=0.02):
    """``boxes`` rectangular softboxes (30 to 60 degrees wide) at random directions above the
    horizon, each of ``radiance`` (white), on a black room lit ``ambient``."""
    rng = numpy_rng(key)
    lights = []
    for i in range(boxes):
        az = 2 * math.pi * (i + rng.uniform(0.2, 0.8)) / boxes
        el = rng.uniform(0.1, 0.9)
        c = (math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az))
        right = (math.cos(az), 0.0, -math.sin(az))
        hw, hh = rng.uniform(0.25, 0.5), rng.uniform(0.15, 0.35)
        lights.append(envmap.RectLight(c, right, hw, hh, (radiance,) * 3))
    base = envmap.from_function(kind, lambda d: jnp.full((*d.shape[:-1], 3), ambient), size)
    return _plus(base, _lights(kind, size, lights))


def checker_room(key, kind="cube", size=32, *, squares=4, bright=1.0, dark=0.1):
    """A checkerboard of ``squares`` per wall edge on each face of the cube around the origin,
    its colours ``bright`` and ``dark`` tinted by a random colour."""
    tint = jnp.asarray(0.6 + 0.4 * numpy_rng(key).uniform(size=3), jnp.float32)

    def radiance(d):
        m = jnp.max(jnp.abs(d), axis=-1, keepdims=True)
        p = d / m  # on the cube [-1, 1]^3
        cells = jnp.floor((p + 1) * squares / 2 + 1e-6).astype(jnp.int32)
        parity = jnp.sum(cells, axis=-1, keepdims=True) % 2
        return jnp.where(parity == 0, bright, dark) * tint

    return envmap.from_function(kind, radiance, size, supersample=2)


def sh_field(key, kind="cube", size=32, *, bands=3, mean=1.0, contrast=0.5):
    """A smooth positive field: ``mean`` times ``exp`` of a random combination of the real SH
    basis up to band ``bands`` (``contrast`` the standard deviation of each coefficient)."""
    k = (bands + 1) ** 2
    coeffs = contrast * jax.random.normal(key, (k, 3))
    coeffs = coeffs.at[0].set(0.0)
    return envmap.from_function(
        kind, lambda d: mean * jnp.exp(sh.evaluate(coeffs, d)), size, supersample=2
    )


def room(key, kind="cube", size=32, *, center=(0.5, -0.5, 0.3)):
    """:func:`data_synth.room` drawn from ``key``, baked into a cube map at ``center`` by the
    JAX rasterizer (render to texture), resampled to ``kind`` unless that is ``"cube"``."""
    from fresnelfit import render

    from .scenes import room as _room

    cube = render.render_cube(_room(key).scene, center, int(np.atleast_1d(size)[0]))
    return cube if kind == "cube" else envmap.resample(cube, kind, size, supersample=2)


def probe(key, kind="cube", size=32):
    """The bundled Courtyard probe (CC0), resampled to ``kind`` at ``size``."""
    del key  # nothing is drawn
    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as path:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
            m = fio.read_envmap(path)
    return envmap.resample(m, kind, size, supersample=2)


def make(name: str, key, kind="cube", size=32):
    """The environment ``name`` (one of :data:`KINDS`) drawn from ``key``."""
    fns = {
        "sky": sky,
        "studio": studio,
        "checker_room": checker_room,
        "sh_field": sh_field,
        "room": room,
        "probe": probe,
    }
    if name not in fns:
        raise ValueError(f"environment must be one of {KINDS}; got {name!r}")
    return fns[name](key, kind, size)
