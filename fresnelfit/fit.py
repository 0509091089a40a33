r"""Fitting a material to images with optimistix: Fresnel (IOR, R0, conductor eta and k), the
Phong exponent and the albedos, with uncertainties.

    result = fit.fit(images, mesh, cameras, environment, guess, free=("ior", "exponent", "kd"))
    result.params["ior"], result.stderr["ior"], result.converged

**The model.**  Each view's image is :func:`fresnelfit.render.shade_samples` of the view's
samples (rasterized once: the geometry and cameras are known, only the material is fitted) with
a ``Coated`` or ``Plastic`` shader of the material; ``environment`` is a
:class:`~fresnelfit.shading.Environment`.  Only the covered samples are shaded, and an exact
Phong sum is tabulated once at their reflection directions
(:meth:`~fresnelfit.shading.Environment.with_lookups`, up to :data:`TABLE_BYTES`), so an
iteration costs one ``exp`` per sample and texel.  The residual is
``sqrt(weight) * (image - observed)`` over every pixel, channel and view (pixels outside the
mask have weight 0), or its Huber version ``sign(r) sqrt(2 huber(r))`` with ``loss="huber"``.

**Parameters.**  ``free`` names leaves of the initial ``material``: ``"kd"``, ``"ks"``,
``"exponent"`` (the material must be glossy), and those of its Fresnel model: ``"ior"``
(``Dielectric``, ``SchlickTransmitted``), ``"r0"`` (``Schlick``), ``"eta"`` and ``"k"``
(``Conductor``).  Each is optimised through a bijection onto its valid range and reported in
natural units: ``ior = ior_outside + e^u`` (so ``ior > ior_outside``), ``r0``, ``kd`` and
``ks`` in ``(0, 1)`` by a logistic, ``exponent``, ``eta``, ``k`` ``= e^u``.  A per-channel leaf
(``kd`` of shape ``[C]``) is fitted per channel.

**Solvers.**  The residual follows optimistix's contract, ``fn(params, args)`` with the data in
``args``.  The default is ``optimistix.LevenbergMarquardt``; any optimistix least-squares
solver (``Dogleg``, ``GaussNewton``, ...) or minimiser (``BFGS``, ...; it minimises half the
sum of squares) can be passed.  Iterations run one compiled step at a time, so the loss of
every iteration is kept and ``progress`` can show it.

**Uncertainty.**  At the solution, with ``J`` the Jacobian of the residual in the unconstrained
parameters and ``s^2 = RSS / (n - p)`` the residual variance (``n`` residuals of non-zero
weight, ``p`` parameters), ``Cov_u = s^2 (J^T J)^{-1}`` (Gauss-Newton), mapped to natural units
through the bijections' derivatives ``D``: ``Cov = D Cov_u D``.  ``stderr`` is the square root
of its diagonal.  The intervals are first-order: they are right when the noise is Gaussian, the
model is right and the fit is well determined (tests check their coverage).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree

from . import _programs
from . import render as _render
from . import shading as _shading
from ._fit_params import _check_free, _check_images, _natural, _Param, _with
from .camera import Camera
from .mesh import Mesh

__all__ = [
    "FREE",
    "SAMPLE_BUCKET",
    "STATIONARY_COSINE",
    "TABLE_BYTES",
    "BatchFitResult",
    "FitResult",
    "fit",
    "fit_batch",
]

#: The names ``free`` accepts, by where they live.
FREE = ("kd", "ks", "exponent", "ior", "r0", "eta", "k")
_SHADERS = {"coated": _shading.Coated, "plastic": _shading.Plastic}
_LOSSES = ("l2", "huber")


# --------------------------------------------------------------------------------------------
# Results


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` found.

    ``params``, ``stderr``: ``{name: value}`` in natural units (floats, or arrays for
    per-channel leaves); ``material``: the fitted Material; ``labels``: the flat parameter
    names (``"kd[0]"``, ...) that index ``covariance`` and ``correlation``; ``residuals``: the
    final ``image - observed`` of each view (0 outside the mask); ``loss``: half the sum of
    squared residuals; ``loss_history``: the loss after each iteration (the first entry is
    the start); ``iterations``, ``converged``, ``result`` (optimistix's result message),
    ``wall_time`` (s, compilation included); with several starts, ``starts``: each start's
    ``(params, loss, converged)`` and ``spread``: the standard deviation of each parameter
    over the starts that converged to the best loss's neighbourhood.
    """

    params: dict
    stderr: dict
    material: _shading.Material
    labels: list[str]
    covariance: np.ndarray
    correlation: np.ndarray
    residuals: list[np.ndarray]
    loss: float
    loss_history: list[float]
    iterations: int
    converged: bool
    result: str
    wall_time: float
    starts: list = dataclasses.field(default_factory=list)
    spread: dict = dataclasses.field(default_factory=dict)

    def interval(self, name: str, level: float = 0.95):
        """The two-sided ``level`` interval of parameter ``name`` (normal approximation)."""
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + level / 2))
        v, s = np.asarray(self.params[name]), np.asarray(self.stderr[name])
        return v - z * s, v + z * s


def _to_py(x):
    a = np.asarray(x, np.float64)
    return float(a) if a.ndim == 0 else a


def _labels(params, u) -> list[str]:
    out = []
    for p in params:
        shape = np.shape(u[p.name])
        if shape == ():
            out.append(p.name)
        else:
            out.extend(f"{p.name}[{i}]" for i in range(int(np.prod(shape))))
    return out


# --------------------------------------------------------------------------------------------
# The problem


class _Problem(eqx.Module):
    """The data of one fit (the ``args`` of the residual): the ``M`` samples the mesh covers,
    all views together (unit ``normal`` and ``view`` ``[M, 3]``, their flat ``index`` into
    ``background`` ``[V, kH, kW, C]``, the radiance of the uncovered samples), targets
    ``[V, H, W, C]``, sqrt weights, environment (tabulated at the samples' reflection
    directions when its specular is the exact Phong sum) and base material."""

    normal: jax.Array
    view: jax.Array
    index: jax.Array
    background: jax.Array
    observed: jax.Array  # [V, H, W, C]
    sqrt_w: jax.Array  # [V, H, W, C]
    environment: _shading.Environment
    material: _shading.Material
    huber_delta: jax.Array | None
    supersample: int = eqx.field(static=True)

    def images(self, shader) -> jax.Array:
        """``shader`` at the covered samples, the background elsewhere, box-filtered:
        ``[V, H, W, C]`` (what :func:`fresnelfit.render.shade_samples` gives per view, for
        the covered samples' cost only)."""
        colour = shader(self.normal, self.view)
        bg = self.background
        v, kh, kw, c = bg.shape
        flat = bg.reshape(-1, c).astype(colour.dtype)
        # Padding samples write to one scratch row past the end, dropped again.
        flat = jnp.concatenate([flat, jnp.zeros((1, c), flat.dtype)])
        flat = flat.at[self.index].set(colour)[:-1]
        box = lambda x: _render._box(x, self.supersample)  # noqa: E731
        return jax.vmap(box)(flat.reshape(v, kh, kw, c))


#: The covered samples of a fit are padded to a multiple of this many: fits of other objects
#: (or views) at the same image size then share one compilation.
SAMPLE_BUCKET = 2048

#: The largest Phong table (``PhongTable``, bytes) a fit makes; above it, the exact Phong sum
#: is evaluated afresh at each iteration (slower, bounded memory).
TABLE_BYTES = 1 << 30


def _residual_fn(params: tuple[_Param, ...], shader_cls):
    def residual(u, problem: _Problem):
        material = _with(problem.material, params, _natural(u, params, problem.material))
        images = problem.images(shader_cls(material, problem.environment))
        r = problem.sqrt_w * (images - problem.observed)
        if problem.huber_delta is not None:
            d = problem.huber_delta
            a = jnp.abs(r)
            huber = jnp.where(a <= d, 0.5 * r * r, d * (a - 0.5 * d))
            r = jnp.sign(r) * jnp.sqrt(2 * huber)
        return r

    return residual


def _tabulated(environment, material, normal, view):
    """``environment`` with its exact Phong sum tabulated at the samples' reflection
    directions (:meth:`~fresnelfit.shading.Environment.with_lookups`) when that is what the
    shader evaluates and the table fits in :data:`TABLE_BYTES`; else as it is."""
    if environment.specular_method != "exact" or material.exponent is None:
        return environment
    texels = int(np.count_nonzero(np.asarray(environment.map.solid_angles()) > 0))
    if 8.0 * normal.shape[0] * texels > TABLE_BYTES:
        return environment
    # r = reflect(v, n) as the shaders compute it, in NumPy (eager JAX would compile each
    # operation; the table needs the directions, not the shader's rounding of them).
    n, v = (np.asarray(x, np.float64) for x in (normal, view))
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    r = 2 * np.sum(n * v, axis=-1, keepdims=True) * n - v
    return environment.with_lookups(r.astype(np.float32))


def _prepare(
    solver,
    observed,
    mesh,
    cameras,
    environment,
    material,
    free,
    shader,
    mask,
    weights,
    loss,
    supersample,
    huber_delta,
):
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a fresnelfit.mesh.Mesh; got {type(mesh).__name__}")
    if not isinstance(environment, _shading.Environment):
        raise TypeError(
            "environment must be a fresnelfit.shading.Environment; got "
            f"{type(environment).__name__}"
        )
    if not isinstance(material, _shading.Material):
        raise TypeError(
            f"material must be a fresnelfit.shading.Material; got {type(material).__name__}"
        )
    if shader not in _SHADERS:
        raise ValueError(f"shader must be one of {tuple(_SHADERS)}; got {shader!r}")
    if loss not in _LOSSES:
        raise ValueError(f"loss must be one of {_LOSSES}; got {loss!r}")
    params = _check_free(free, material)
    shader_cls = _SHADERS[shader]
    shader_cls(material, environment)  # checks the material suits the shader (Plastic: IOR)
    images, cams, masks, wts = _check_images(observed, cameras, environment, mask, weights)
    h, w, c = images[0].shape
    k = _render._check_supersample(supersample)
    kw = {}
    if len(cams) > 1:  # the views share one compiled rasterizer
        clips = [cam.project(mesh.vertices) for cam in cams]
        kw = _render._shared_capacities(clips, mesh.faces, (k * h, k * w), kw)
    samples, sqrt_w = [], []
    for i, cam in enumerate(cams):
        s = _render.view_samples(mesh, cam, (h, w), channels=c, supersample=k, background=0.0, **kw)
        samples.append(s)
        covered = np.asarray(s.mask).reshape(h, k, w, k).all(axis=(1, 3))
        m = covered if masks[i] is None else masks[i]
        wt = (
            np.ones((h, w, c))
            if wts[i] is None
            else np.broadcast_to(wts[i].reshape(h, w, -1), (h, w, c))
        )
        wt = wt * m[..., None]
        if not np.any(wt > 0):
            raise ValueError(
                f"view {i} has no pixel to fit: its mask (or weights) is all zero"
                + (
                    " (the default mask keeps the pixels the mesh covers fully)"
                    if masks[i] is None
                    else ""
                )
            )
        sqrt_w.append(np.sqrt(wt))
    delta = None
    if loss == "huber":
        delta = (
            0.01 * float(np.mean(np.abs(np.stack(images)))) if huber_delta is None else huber_delta
        )
        if not (np.isfinite(delta) and delta > 0):
            raise ValueError(f"huber_delta must be a positive number; got {huber_delta!r}")
        delta = jnp.float32(delta)
    covered = np.concatenate([np.asarray(s.mask).ravel() for s in samples])
    index = np.flatnonzero(covered)
    if index.size == 0:
        raise ValueError("the mesh covers no pixel of any view: check the cameras and the mesh")
    # Padded to a multiple of SAMPLE_BUCKET (copies of the first sample, written to a scratch
    # row), so that views of other objects at the same image size reuse the compiled steps.
    pad = (-index.size) % SAMPLE_BUCKET
    picked = np.concatenate([index, np.full(pad, index[0])])
    normal, view = (
        jnp.asarray(
            np.concatenate([np.asarray(getattr(s, a)).reshape(-1, 3) for s in samples])[picked]
        )
        for a in ("normal", "view")
    )
    index = np.concatenate([index, np.full(pad, covered.size)])
    environment = _tabulated(environment, material, normal, view)
    problem = _Problem(
        normal,
        view,
        jnp.asarray(index, jnp.int32),
        jnp.stack([s.background for s in samples]),
        jnp.asarray(np.stack(images)),
        jnp.asarray(np.stack(sqrt_w), jnp.float32),
        environment,
        material,
        delta,
        samples[0].supersample,
    )
    spec = _Spec(params, shader_cls, _check_solver(solver))
    u0 = {p.name: jnp.asarray(p.inverse(p.where(material), material), jnp.float32) for p in params}
    return spec, problem, u0


def _default_solver():
    return optx.LevenbergMarquardt(rtol=1e-5, atol=1e-7)


def _check_solver(solver):
    if solver is None:
        return _default_solver()
    if not isinstance(solver, optx.AbstractLeastSquaresSolver | optx.AbstractMinimiser):
        raise TypeError(
            "solver must be an optimistix least-squares solver or minimiser (e.g. "
            "optimistix.Dogleg(rtol, atol), optimistix.BFGS(rtol, atol)); got "
            f"{type(solver).__name__}"
        )
    return solver


@dataclasses.dataclass(frozen=True)
class _Spec:
    """What a fit's compiled functions depend on besides the data: the free parameters, the
    shader class and the solver.  Hashable and equal across calls, so ``eqx.filter_jit``
    (which treats it as static) compiles each structure once per process; picklable (a
    module-level shader class and solver), so a later process loads what an earlier one
    compiled (:mod:`fresnelfit._programs`)."""

    params: tuple[_Param, ...]
    shader_cls: type
    solver: Any

    def residual(self):
        return _residual_fn(self.params, self.shader_cls)

    def objective(self):
        """``fn(y, args) -> (out, aux)`` as the solver wants it: the residual for least
        squares, half its sum of squares for a minimiser; aux is the loss."""
        residual, minimiser = self.residual(), isinstance(self.solver, optx.AbstractMinimiser)

        def fn(u, problem):
            r = residual(u, problem)
            loss = 0.5 * jnp.sum(r * r)
            return (loss if minimiser else r), loss

        return fn


_TAGS = frozenset()


def _init_state(spec: _Spec, u, problem):
    fn = spec.objective()
    f_struct, aux_struct = jax.eval_shape(fn, u, problem)
    return spec.solver.init(fn, u, problem, {}, f_struct, aux_struct, _TAGS)


@_programs.jit
def _init(spec: _Spec, u, problem):
    """The arrays of the solver's initial state, as a flat list.  The rest of a state
    (closures over the objective, which no later process could be handed) is made again
    inside each step, so that the steps' arguments and results are arrays and plain values
    (:mod:`fresnelfit._programs` keeps them across processes)."""
    return jax.tree.leaves(eqx.filter(_init_state(spec, u, problem), eqx.is_array))


@_programs.jit
def _step(spec: _Spec, u, arrays, problem):
    """One solver step from the state's flat ``arrays``: ``(u, arrays, loss, done, result)``,
    ``loss`` the loss at the returned ``u`` when the state holds it (Gauss-Newton family:
    its aux), else ``None``."""
    state0 = _init_state(spec, u, problem)
    dynamic, rest = eqx.partition(state0, eqx.is_array)
    state = eqx.combine(jax.tree.unflatten(jax.tree.structure(dynamic), arrays), rest)
    fn = spec.objective()
    u, state, _ = spec.solver.step(fn, u, problem, {}, state, _TAGS)
    done, result = spec.solver.terminate(fn, u, problem, {}, state, _TAGS)
    loss = state.aux if isinstance(spec.solver, optx.AbstractGaussNewton) else None
    return u, jax.tree.leaves(eqx.filter(state, eqx.is_array)), loss, done, result


@_programs.jit
def _loss(spec: _Spec, u, problem):
    return spec.objective()(u, problem)[1]


@_programs.jit
def _terms(spec: _Spec, u, problem, material):
    return _terms_fn(spec.residual(), spec.params, material)(u, problem)


@_programs.jit
def _images(spec: _Spec, material, problem):
    return problem.images(spec.shader_cls(material, problem.environment))


def _run(spec: _Spec, u, problem, max_steps: int, progress=None):
    """Iterate ``spec.solver`` from ``u`` one compiled step at a time, keeping the loss."""
    state = _init(spec, u, problem)
    history = [float(_loss(spec, u, problem))]
    result = optx.RESULTS.nonlinear_max_steps_reached
    steps = 0
    for steps in range(1, max_steps + 1):
        # A Gauss-Newton-family state holds the loss at the point its step returns (the last
        # accepted one), so the history costs no extra evaluation; others recompute it.
        u, state, loss, done, res = _step(spec, u, state, problem)
        history.append(float(_loss(spec, u, problem) if loss is None else loss))
        if progress is not None:
            progress(steps, history[-1])
        if bool(done):
            result = res
            break
    converged = bool(result == optx.RESULTS.successful)
    return u, history, steps, converged, _message(result)


def _message(result) -> str:
    for name in ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence", "singular"):
        r = getattr(optx.RESULTS, name, None)
        if r is not None and result == r:
            return name
    return str(result)


def _flat(u: dict, params) -> tuple[jax.Array, Callable]:
    """``u`` as one vector in the order of ``params`` (the order of ``labels``; a dict would
    ravel in sorted-key order), and the map back to a dict."""
    flat, unravel = ravel_pytree([u[p.name] for p in params])
    return flat, lambda v: dict(zip((p.name for p in params), unravel(v), strict=True))


#: A stalled solve (no accepted step to stop on, as happens at a float32 minimum) counts as
#: converged when the residual is orthogonal to every Jacobian column to this cosine: the
#: first-order optimality condition J^T r = 0 up to float32 rounding.  At a cosine c the
#: parameter is about c sqrt(n) standard errors from the stationary point (n residuals).
STATIONARY_COSINE = 1e-4


def _terms_fn(residual, params, material):
    """``terms(u, problem) -> (r, J, D)``: the flat residual, its Jacobian in the flat
    unconstrained parameters (in ``params`` order) and the bijections' derivatives."""

    def terms(u, problem):
        flat, unravel = _flat(u, params)
        r_of = lambda v: residual(unravel(v), problem).ravel()  # noqa: E731
        d = _flat({q.name: q.derivative(u[q.name], material) for q in params}, params)[0]
        return r_of(flat), jax.jacfwd(r_of)(flat), d

    return terms


def _stationary(r, jac) -> bool:
    r, jac = np.asarray(r, np.float64), np.asarray(jac, np.float64)
    g = np.abs(jac.T @ r)
    scale = np.linalg.norm(jac, axis=0) * np.linalg.norm(r)
    return bool(np.all(g <= STATIONARY_COSINE * scale))


def _covariance(r, jac, d, n: int):
    """Gauss-Newton covariance in natural units, correlation and standard errors (module
    docstring) from the flat residual ``r``, Jacobian ``jac`` and bijection derivatives ``d``;
    ``n`` residuals of non-zero weight."""
    r, jac, d = (np.asarray(x, np.float64) for x in (r, jac, d))
    p = jac.shape[1]
    s2 = float(r @ r) / max(n - p, 1)
    cov = s2 * np.linalg.pinv(jac.T @ jac) * np.outer(d, d)
    sd = np.sqrt(np.maximum(np.diag(cov), 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    return cov, corr, sd


def _split(flat_values, params, u) -> dict:
    """A flat vector (``params`` order) as ``{name: float or array}`` shaped as ``u``."""
    out, offset = {}, 0
    for p in params:
        shape = np.shape(u[p.name])
        size = int(np.prod(shape))
        block = np.asarray(flat_values[offset : offset + size])
        out[p.name] = float(block[0]) if shape == () else block.reshape(shape)
        offset += size
    return out


def _random_start(params, material, rng) -> dict:
    out = {}
    for p in params:
        shape = np.shape(p.where(material))
        lo = np.asarray(p.lo(material), np.float64)
        if p.name == "ior":
            x = lo * rng.uniform(1.1, 3.0, shape)
        elif p.name == "exponent":
            x = np.exp(rng.uniform(math.log(2.0), math.log(1e3), shape))
        elif p.name in ("eta", "k"):
            x = rng.uniform(0.1, 4.0, shape)
        else:  # kd, ks, r0 in (0, 1)
            x = rng.uniform(0.05, 0.95, shape)
        out[p.name] = p.inverse(x, material)
    return out


# --------------------------------------------------------------------------------------------
# Public API


def fit(
    observed,
    mesh: Mesh,
    cameras,
    environment: _shading.Environment,
    material: _shading.Material,
    *,
    free=("ior", "exponent", "kd"),
    shader: str = "coated",
    mask=None,
    weights=None,
    loss: str = "l2",
    huber_delta: float | None = None,
    supersample: int = 1,
    solver=None,
    max_steps: int = 100,
    starts: int = 1,
    key=None,
    progress: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Fit the ``free`` parameters of ``material`` to ``observed`` (module docstring).

    **Arguments:** ``observed``: an image ``[H, W, C]`` or a list (or ``[V, H, W, C]``), with
    ``cameras`` one :class:`~fresnelfit.camera.Camera` or a list of the same length; ``mesh``
    (with normals); ``environment``; ``material``: the initial guess, whose Fresnel model says
    what ``"ior"``/``"r0"``/``"eta"``/``"k"`` mean; ``shader``: ``"coated"`` or
    ``"plastic"``; ``mask``: ``[H, W]`` bool per view (default: the pixels the mesh covers
    fully); ``weights``: ``[H, W]`` or ``[H, W, C]`` per view; ``loss``: ``"l2"`` or
    ``"huber"`` (``huber_delta``, default 1% of the mean observed value); ``supersample``:
    as :func:`fresnelfit.render.render`; ``solver``: an optimistix least-squares solver or
    minimiser (default Levenberg-Marquardt, rtol 1e-5, atol 1e-7: float32 residuals); ``max_steps``;
    ``starts``: the number of starts (the first is ``material``, the others drawn from
    ``key``, a JAX PRNG key, across the parameters' valid ranges: IOR 1.1 to 3 times
    ``ior_outside``, exponent 2 to 1000 log-uniformly, albedos and R0 0.05 to 0.95);
    ``progress(iteration, loss)`` is called after each iteration.

    **Returns:** a :class:`FitResult` (the best start's).

    **Raises** ``ValueError``/``TypeError`` before any solving for mismatched image and
    camera counts, images of the wrong size or with NaN, an all-zero mask, unknown free names,
    an initial value outside a parameter's valid range, bad options.
    """
    t0 = time.perf_counter()
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ValueError(f"starts must be a positive int; got {starts!r}")
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int; got {max_steps!r}")
    spec, problem, u0 = _prepare(
        solver,
        observed,
        mesh,
        cameras,
        environment,
        material,
        free,
        shader,
        mask,
        weights,
        loss,
        supersample,
        huber_delta,
    )
    params = spec.params
    rng = np.random.default_rng(
        None if key is None else np.asarray(jax.random.key_data(key)).ravel().tolist()
    )
    runs = []
    for i in range(starts):
        u = (
            u0
            if i == 0
            else {
                k: jnp.asarray(v, jnp.float32)
                for k, v in _random_start(params, material, rng).items()
            }
        )
        runs.append(_run(spec, u, problem, max_steps, progress if i == 0 else None))
    best = min(
        range(starts), key=lambda i: runs[i][1][-1] if np.isfinite(runs[i][1][-1]) else np.inf
    )
    u, history, steps, converged, message = runs[best]
    natural = _natural(u, params, material)
    fitted = _with(material, params, natural)
    r, jac, d = _terms(spec, u, problem, material)
    if not converged and _stationary(r, jac):
        converged, message = True, f"stationary ({message}: no accepted step to stop on)"
    cov, corr, sd = _covariance(r, jac, d, int(jnp.sum(problem.sqrt_w > 0)))
    stderr = _split(sd, params, u)
    images = _images(spec, fitted, problem)
    residuals = list(np.asarray((images - problem.observed) * (problem.sqrt_w > 0)))
    start_info, spread = [], {}
    if starts > 1:
        for uu, hist, _, conv, _ in runs:
            start_info.append(
                ({k: _to_py(v) for k, v in _natural(uu, params, material).items()}, hist[-1], conv)
            )
        best_loss = history[-1]
        near = [s for s in start_info if s[1] <= best_loss * 1.01 + 1e-12]
        for p in params:
            spread[p.name] = _to_py(np.std([np.asarray(s[0][p.name]) for s in near], axis=0))
    return FitResult(
        params={k: _to_py(v) for k, v in natural.items()},
        stderr=stderr,
        material=fitted,
        labels=_labels(params, u),
        covariance=cov,
        correlation=corr,
        residuals=residuals,
        loss=history[-1],
        loss_history=history,
        iterations=steps,
        converged=converged,
        result=message,
        wall_time=time.perf_counter() - t0,
        starts=start_info,
        spread=spread,
    )


@dataclasses.dataclass
class BatchFitResult:
    """What :func:`fit_batch` found for ``B`` observations: ``params`` and ``stderr``
    ``{name: [B, ...]}`` (natural units), ``loss`` ``[B]``, ``iterations`` ``[B]``,
    ``converged`` ``[B]`` bool (the solver's test, or :data:`STATIONARY_COSINE` when it
    stalled: then ``stalled`` is True), ``devices`` (how many the batch was sharded over) and
    ``wall_time`` (s, compilation included)."""

    params: dict
    stderr: dict
    loss: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    stalled: np.ndarray
    devices: int
    wall_time: float


def fit_batch(
    observed,
    mesh: Mesh,
    camera: Camera,
    environment: _shading.Environment,
    material: _shading.Material,
    *,
    free=("ior", "exponent", "kd"),
    shader: str = "coated",
    mask=None,
    weights=None,
    loss: str = "l2",
    huber_delta: float | None = None,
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
    obs = np.asarray(observed, np.float64)
    if obs.ndim != 4:
        raise ValueError(
            f"observed must be a batch of images [B, H, W, C]; got shape {list(obs.shape)}"
        )
    if not np.all(np.isfinite(obs)):
        bad = sorted({int(i) for i in np.nonzero(~np.isfinite(obs))[0]})[:5]
        raise ValueError(f"observed has NaN or Inf values (in batch entries {bad})")
    if not isinstance(camera, Camera):
        raise TypeError(f"camera must be one fresnelfit.camera.Camera; got {type(camera).__name__}")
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
        huber_delta,
    )
    params, solver = spec.params, spec.solver
    residual, fn = spec.residual(), spec.objective()
    devs = list(jax.devices() if devices is None else devices)
    b = obs.shape[0]
    pad = (-b) % len(devs)
    batch = np.concatenate([obs, np.repeat(obs[:1], pad, axis=0)]) if pad else obs
    mesh_ = jax.sharding.Mesh(np.array(devs), ("batch",))
    sharding = jax.sharding.NamedSharding(mesh_, jax.sharding.PartitionSpec("batch"))
    batch = jax.device_put(jnp.asarray(batch, jnp.float32)[:, None], sharding)  # [B, 1, H, W, C]
    terms = _terms_fn(residual, params, material)

    def solve_one(target):
        prob = eqx.tree_at(lambda q: q.observed, problem, target)
        solve = optx.minimise if isinstance(solver, optx.AbstractMinimiser) else optx.least_squares
        sol = solve(fn, solver, u0, prob, has_aux=True, max_steps=max_steps, throw=False)
        u, steps = sol.value, sol.stats["num_steps"]
        r, jac, d = terms(u, prob)
        return (
            _natural(u, params, material),
            r,
            jac,
            d,
            steps,
            sol.result == optx.RESULTS.successful,
        )

    out = jax.jit(jax.vmap(solve_one))(batch)
    natural, r, jac, d, steps, success = jax.tree_util.tree_map(lambda x: np.asarray(x)[:b], out)
    n = int(jnp.sum(problem.sqrt_w > 0))
    stationary = np.array([_stationary(r[i], jac[i]) for i in range(b)])
    sds = [_covariance(r[i], jac[i], d[i], n)[2] for i in range(b)]
    per = [_split(sd, params, u0) for sd in sds]
    stderr = {q.name: np.stack([np.asarray(s[q.name]) for s in per]) for q in params}
    losses = 0.5 * np.einsum("bi,bi->b", r.astype(np.float64), r.astype(np.float64))
    converged = success | stationary
    return BatchFitResult(
        params={k: np.asarray(v, np.float64) for k, v in natural.items()},
        stderr=stderr,
        loss=np.asarray(losses, np.float64),
        iterations=np.asarray(steps),
        converged=np.asarray(converged),
        stalled=np.asarray(converged & ~success),
        devices=len(devs),
        wall_time=time.perf_counter() - t0,
    )
