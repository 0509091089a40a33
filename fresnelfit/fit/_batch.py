""":func:`fit_batch` (:mod:`fresnelfit.fit`): many observations of one view fitted as one
``vmap``-ed solve, sharded over devices."""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import lighting as _lighting
from .. import shading as _shading
from .._validate import check_memory
from ..camera import Camera
from ..mesh import Mesh
from . import _stats
from ._params import _check_radiance, _fit_dtype, _natural, _with
from ._problem import (
    L2,
    Huber,
    _check_delta,
    _check_loss,
    _fit_bytes,
    _labels,
    _prepare,
    _residual_scale,
    _split,
    _terms_fn,
)


@dataclasses.dataclass
class BatchFitResult:
    """What :func:`fit_batch` found for ``B`` observations: ``params`` and ``stderr``
    ``{name: [B, ...]}`` (natural units), ``loss`` ``[B]``, ``iterations`` ``[B]``,
    ``converged`` ``[B]`` bool (the solver's test, or :data:`STATIONARY_COSINE` when it
    stalled: then ``stalled`` is True), ``devices`` (how many the batch was sharded over),
    ``wall_time`` (s, compilation included), and per observation, as :class:`FitResult`:
    ``labels``, ``unidentified`` ``[B, P]`` bool over the labels (``stderr`` then ``inf``),
    ``residual_rms``, ``noise_rms`` and ``misfit`` ``[B]``."""

    params: dict
    stderr: dict
    loss: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    stalled: np.ndarray
    devices: int
    wall_time: float
    labels: list[str] = dataclasses.field(default_factory=list)
    unidentified: np.ndarray | None = None
    residual_rms: np.ndarray | None = None
    noise_rms: np.ndarray | None = None
    misfit: np.ndarray | None = None


def fit_batch(
    observed,
    mesh: Mesh,
    camera: Camera,
    environment: _lighting.Environment,
    material: _shading.Material,
    *,
    free=("ior", "exponent", "kd"),
    shader: type[_shading.AbstractShader] = _shading.Coated,
    mask=None,
    weights=None,
    loss: L2 | Huber | None = None,
    supersample: int = 1,
    solver=None,
    max_steps: int = 100,
    devices=None,
) -> BatchFitResult:
    """Fit each of ``B`` observations ``[B, H, W, C]`` (one view each, all seen by
    ``camera``) from the same initial ``material``: one ``vmap``-ed solve, its batch sharded
    over ``devices`` (default ``jax.devices()``) with :mod:`jax.sharding`, so the same call
    runs on several CPU devices, GPUs or hosts (with :func:`jax.distributed.initialize`).  The
    batch is padded to a multiple of the device count (the padding is dropped).  Arguments as
    :func:`fit` (``mask`` and ``weights`` shared by every observation); results equal fitting
    each observation alone with :func:`fit`.
    """
    t0 = time.perf_counter()
    obs = _check_radiance(observed, "observed")
    if obs.ndim != 4:
        raise ValueError(
            f"observed must be a batch of images [B, H, W, C]; got shape {list(obs.shape)}"
        )
    if obs.shape[0] == 0:
        raise ValueError(f"observed must hold at least one image; got shape {list(obs.shape)}")
    devs = _check_devices(devices)
    if not np.all(np.isfinite(obs)):
        bad = sorted({int(i) for i in np.nonzero(~np.isfinite(obs))[0]})[:5]
        raise ValueError(f"observed has NaN or Inf values (in batch entries {bad})")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be one fresnelfit.camera.Camera; got {type(camera).__name__}")
    # Each entry's own default Huber delta, as fit takes it from the entry in the fit's
    # precision (checked before anything is set up).
    entries = [obs[i].astype(_fit_dtype())[None] for i in range(obs.shape[0])]
    deltas = None
    if isinstance(_check_loss(loss), Huber):
        deltas = [_check_delta(loss.delta, e, f"observed[{i}]") for i, e in enumerate(entries)]
    spec, problem, u0 = _prepare(
        solver,
        obs[0],
        mesh,
        camera,
        environment,
        material,
        free,
        shader,
        mask,
        weights,
        loss,
        supersample,
        tabulate_for_start=False,
    )
    params, solver = spec.params, spec.solver
    per_device = -(-obs.shape[0] // len(devs))
    one = _fit_bytes(
        int(np.size(problem.samples.mask)),
        problem.observed.shape[-1],
        problem.samples.view.shape[0],
        environment,
        material,
        sum(int(np.size(p.where(material))) for p in params),
    )
    check_memory(
        one * per_device,
        f"a batch of {obs.shape[0]} fits ({per_device} at once on each of {len(devs)} devices)",
        hint="split the batch, or give more devices",
    )
    residual, fn = spec.residual(), spec.objective()
    b = obs.shape[0]
    pad = (-b) % len(devs)
    dtype = problem.observed.dtype
    scales = [_residual_scale(problem.sqrt_w, e) for e in entries]  # each entry's, as fit's
    mesh_ = jax.sharding.Mesh(np.array(devs), ("batch",))
    sharding = jax.sharding.NamedSharding(mesh_, jax.sharding.PartitionSpec("batch"))

    def batched(values, shape=()):
        x = np.asarray(values, np.float64).reshape(b, *shape)
        x = np.concatenate([x, np.repeat(x[:1], pad, axis=0)]) if pad else x
        return jax.device_put(jnp.asarray(x, dtype), sharding)

    batch = batched(obs, (1, *obs.shape[1:]))  # [B, 1, H, W, C]
    scale_b = batched(scales)
    delta_b = scale_b if deltas is None else batched(deltas)  # (unused without Huber)
    terms = _terms_fn(residual, params, material)

    def solve_one(target, scale, delta):
        prob = eqx.tree_at(lambda q: (q.observed, q.scale), problem, (target, scale))
        if deltas is not None:
            prob = eqx.tree_at(lambda q: q.huber_delta, prob, delta)
        solve = optx.minimise if isinstance(solver, optx.AbstractMinimiser) else optx.least_squares
        sol = solve(fn, solver, u0, prob, has_aux=True, max_steps=max_steps, throw=False)
        u, steps = sol.value, sol.stats["num_steps"]
        r, jac, d = terms(u, prob)
        natural = _natural(u, params, material)
        fitted = _with(material, params, natural)
        images = prob.images(spec.shader_cls(fitted, prob.environment))
        success = sol.result == optx.RESULTS.successful
        return natural, r, jac, d, steps, success, images

    out = jax.jit(jax.vmap(solve_one))(batch, scale_b, delta_b)
    natural, r, jac, d, steps, success, images = jax.tree_util.tree_map(
        lambda x: np.asarray(x)[:b], out
    )
    units = np.asarray(scales, np.float64)
    r = r.astype(np.float64) * units[:, None]  # in the images' units (see _residual_scale)
    jac = jac.astype(np.float64) * units[:, None, None]
    fitted_w = np.asarray(problem.sqrt_w) > 0
    n = int(fitted_w.sum())
    stationary = np.array([_stats.stationary(r[i], jac[i]) for i in range(b)])
    sqrt_w = np.asarray(problem.sqrt_w, np.float64)
    norms = [float(np.linalg.norm(sqrt_w[0] * entries[i][0])) for i in range(b)]
    stats = [_stats.covariance(r[i], jac[i], d[i], n, norms[i]) for i in range(b)]
    per = [_split(st[2], params, u0) for st in stats]
    stderr = {q.name: np.stack([np.asarray(s[q.name]) for s in per]) for q in params}
    losses = 0.5 * np.einsum("bi,bi->b", r, r)
    converged = success | stationary
    # The residual image of each fit as fit makes it: the fitted images minus the observed
    # (not the solver's residual, which Huber transforms and the weights scale).
    quality = []
    for i in range(b):
        res = (images[i].astype(np.float64) - entries[i].astype(np.float64)) * fitted_w
        quality.append(_stats.goodness(res, entries[i], fitted_w))
    return BatchFitResult(
        params={k: np.asarray(v, np.float64) for k, v in natural.items()},
        stderr=stderr,
        loss=np.asarray(losses, np.float64),
        iterations=np.asarray(steps),
        converged=np.asarray(converged),
        stalled=np.asarray(converged & ~success),
        devices=len(devs),
        wall_time=time.perf_counter() - t0,
        labels=_labels(params, u0),
        unidentified=np.stack([st[3] for st in stats]),
        residual_rms=np.array([q["residual_rms"] for q in quality]),
        noise_rms=np.array([q["noise_rms"] for q in quality]),
        misfit=np.array([q["misfit"] for q in quality]),
    )


def _check_devices(devices) -> list:
    """``devices``: ``None`` (every device) or a non-empty sequence of ``jax.Device``."""
    if devices is None:
        return list(jax.devices())
    if isinstance(devices, str) or not isinstance(devices, list | tuple):
        raise TypeError(
            f"devices must be None or a list of jax devices (e.g. jax.devices()); got {devices!r}"
        )
    if not devices:
        raise ValueError("devices must name at least one device; got an empty list")
    for i, dev in enumerate(devices):
        if not isinstance(dev, jax.Device):
            raise TypeError(f"devices[{i}] must be a jax.Device; got {type(dev).__name__}")
        if dev in devices[:i]:
            raise ValueError(f"devices[{i}] ({dev}) is listed twice: name each device once")
    return list(devices)
