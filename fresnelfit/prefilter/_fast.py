"""The fast method of :mod:`fresnelfit.prefilter`: plans and sums for exact Phong prefiltering.

:func:`_fast` prefilters a map with a concrete exponent through the truncated lobe sums of
:mod:`fresnelfit.prefilter._lobes`.  Its plan (which source texels each target tile must
visit: NumPy
work, about a second for a 6 x 128^2 chain) depends only on the map's kind, grid, sizes and
exponent, so it is made once per process (:func:`_phong_plan`) and kept in the cache folder's
``plans/`` (:mod:`fresnelfit._cache`) for later processes, named by a hash of the job and of
this module's and ``_lobes``' source.  The sums then run as one compiled program per plan
shape, with the plan's arrays as arguments.
"""

from __future__ import annotations

import functools
import hashlib
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import _cache, _programs
from .._validate import check_memory
from ..envmap import AbstractEnvMap
from ..envmap.convert import _LAYERS, _build, _shape
from . import _lobes


def _convention(envmap) -> str | None:
    """A lat-long map's texel grid (``None`` for the other kinds): part of every cache key."""
    return getattr(envmap, "convention", None)


@functools.lru_cache(maxsize=16)
def _local_grid(cls, shape: tuple[int, int], convention: str | None = None):
    """Map-frame texel-centre directions and exact solid angles (float64) of a grid.

    The directions are float32, what a compiled ``texel_directions`` of an unrotated map of this
    kind and shape returns (an eager call may round a few of them differently in the last bit).
    They are nearly but not exactly unit: the definition normalizes them, and both methods sum
    with these same vectors (see :func:`fresnelfit.prefilter._lobes.make_plan`), since a
    direction off by
    one float32 rounding (``~6e-8``) changes a weight by ``s 6e-8`` times the angle to the
    lobe's axis.
    """
    from ..envmap.convert import _LAYERS, _build

    layers = _LAYERS.get(cls, 1)
    h, w = shape

    # One compiled call (eager jnp ops, also those under ensure_compile_time_eval, would compile
    # one by one for every new shape); a compiled executable runs now even when phong is being
    # traced inside a caller's jit (the grid is static).
    with jax.ensure_compile_time_eval():
        template = _build(
            cls, jnp.zeros((layers, h, w, 1), jnp.float32), np.eye(3), convention=convention
        )
    fn = jax.jit(lambda m: m.texel_directions()).lower(template).compile()
    d = np.asarray(fn(template), np.float32).reshape(-1, 3)
    return layers, d, np.asarray(template._solid_angles(h, w), np.float64).reshape(-1)


def _tile_sizes(exponent: float, src_shape, dst_shape) -> tuple[int, int]:
    """Target and source tile edges (texels) for the fast method: bigger tiles for wider
    lobes (fewer, larger dense blocks), smaller ones for narrow lobes (less overhang)."""
    cap = math.acos(math.exp(-20.0 / exponent)) if exponent > 20.0 / 745 else math.pi / 2
    texel = lambda shape: math.pi / 2 / min(shape)  # noqa: E731  (about a cube texel's angle)
    target = 16 if cap / texel(dst_shape) >= 10 else 8
    source = 4 if cap / texel(src_shape) >= 32 else 2
    # No tile larger than the grid (a 16 x 16 tile on a 2 x 2 face would be mostly padding).
    fit = lambda shape, t: min(t, 1 << (min(shape).bit_length() - 1))  # noqa: E731
    return fit(dst_shape, target), fit(src_shape, source)


def _plan_name(cls, src_shape, dst_shape, exponent: float, view, convention) -> str:
    """The name under which the plan of this job is kept across processes, in ``plans/`` of
    fresnelfit's cache folder (:mod:`fresnelfit._cache`): a hash of the job and of the code
    that makes plans, so an edited planner never reads an old plan.  The file holds the name
    too (:func:`fresnelfit.prefilter._lobes.parse_plan`): a renamed file is no other job's plan."""
    code = hashlib.sha256()
    for module in (_lobes, sys.modules[__name__]):
        code.update(Path(module.__file__).read_bytes())
    job = repr(
        (cls.__name__, tuple(src_shape), tuple(dst_shape), float(exponent), view, convention)
    )
    code.update(job.encode())
    return f"phong-{code.hexdigest()[:32]}"


@functools.lru_cache(maxsize=16)
def _phong_plan(
    cls, src_shape, dst_shape, exponent: float, view=None, convention=None
) -> _lobes.Plan:
    """The fast method's plan (:mod:`fresnelfit.prefilter._lobes`): made once per process, and read
    back from the cache folder by later processes (planning a chain is NumPy work that a
    warm first call would otherwise repeat)."""
    folder = _cache.folder("plans")
    name = (
        None
        if folder is None
        else _plan_name(cls, src_shape, dst_shape, exponent, view, convention)
    )
    data = None if folder is None else _cache.read_file(folder, name + ".npz")
    plan = None if data is None else _lobes.parse_plan(data, name)
    if plan is None:
        plan = _make_phong_plan(cls, src_shape, dst_shape, exponent, view, convention)
        if folder is not None:  # a read-only or full disk: plan again next time
            _cache.write_file(folder, name + ".npz", _lobes.dump_plan(plan, name))
    return plan


def _make_phong_plan(cls, src_shape, dst_shape, exponent: float, view, convention):
    layers, d_src, omega = _local_grid(cls, src_shape, convention)
    _, d_dst, _ = _local_grid(cls, dst_shape, convention)
    if view is not None:  # Blinn-Phong: the lobe is about the half vectors h_i
        d_src, omega = _half_vectors(d_src, omega, np.asarray(view))
    a, b = _tile_sizes(exponent, src_shape, dst_shape)
    return _lobes.make_plan(
        d_src,
        omega,
        _lobes.tile_grid(layers, *src_shape, b),
        d_dst,
        _lobes.tile_grid(layers, *dst_shape, a),
        exponent,
    )


def _half_vectors(d, omega, view):
    h = d + view / np.linalg.norm(view)
    n = np.linalg.norm(h, axis=1, keepdims=True)
    ok = n[:, 0] > 1e-6  # l = -v: no half vector; such a texel gets no weight
    return np.where(ok[:, None], h / np.where(ok[:, None], n, 1), d), np.where(ok, omega, 0)


def _check_fast_memory(cls, src_shape, dst_shape, exponent: float, channels: int) -> None:
    """Refuse a fast prefiltering whose plan and results cannot fit (an upper estimate)."""

    layers = _LAYERS.get(cls, 1)
    nt = layers * dst_shape[0] * dst_shape[1]
    ns = layers * src_shape[0] * src_shape[1]
    a, b = _tile_sizes(exponent, src_shape, dst_shape)
    # Source-target pairs within reach: the lobes' caps (weights down to e^-30 of the peak,
    # beyond the truncation's reach) with their tiles' overhang, at most every pair.
    cap = 1 - math.exp(-30.0 / exponent)
    frac = min(1.0, cap + 4 * math.pi / min(src_shape) + 4 * math.pi / min(dst_shape))
    pairs = nt * ns * frac
    # Planning: neighbour queries and bounds per target (~600 B), tiles per source (~200 B),
    # the tile lists (4 B per source tile in reach of each target tile); then the sums and
    # the map (3 arrays of C + 1 floats per target) and one step's weights (~16 MiB).
    nbytes = nt * (600 + 12 * (channels + 1)) + ns * 200 + 4 * pairs / (a * a * b * b) + (1 << 24)
    check_memory(
        nbytes,
        f"fast Phong prefiltering (s = {exponent:g}) of {layers} x {src_shape[0]} x "
        f"{src_shape[1]} texels into {layers} x {dst_shape[0]} x {dst_shape[1]}",
        hint="lower the resolution",
    )


def _fast(envmap: AbstractEnvMap, exponent: float, resolution, view=None) -> AbstractEnvMap:

    cls = type(envmap)
    src_shape, dst_shape = envmap.resolution, _shape(cls, resolution)
    _check_fast_memory(cls, src_shape, dst_shape, exponent, envmap.channels)
    grid = _convention(envmap)
    plan = _phong_plan(cls, src_shape, dst_shape, exponent, view, grid)
    if view is None:
        omega = np.asarray(envmap._solid_angles(*src_shape), np.float64).reshape(-1)
    else:
        _, d_src, omega = _local_grid(cls, src_shape, grid)
        omega = _half_vectors(d_src, omega, np.asarray(view))[1]
    layers = _fast_values(
        plan.device_arrays,
        envmap.levels[0],
        jnp.asarray(omega, jnp.float32),
        jnp.float32(exponent),
        mode=plan.mode,
        n_targets=plan.n_targets,
        shape=tuple(dst_shape),
    )
    return _build(cls, layers, envmap.rotation, convention=grid)


@_programs.jit
def _fast_values(arrays, texels, omega, s, *, mode, n_targets, shape):
    """The fast method's texels ``[L, *shape, C]`` from the plan's device arrays (one compiled
    program per plan shape, the plan's arrays as arguments, not constants)."""
    c = texels.shape[-1]
    radiance = texels.reshape(-1, c)
    w = omega[:, None]
    vals = jnp.concatenate([w * radiance, w], axis=1)
    sums = _lobes.lobe_sums(arrays, vals, s, mode=mode, n_targets=n_targets)
    total = sums[:, -1:]
    values = sums[:, :-1] / jnp.where(total > 0, total, 1.0)  # no weight at all: 0, as brute
    return values.reshape(-1, *shape, c)
