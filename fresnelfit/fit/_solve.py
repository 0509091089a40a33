""":func:`fit` (:mod:`fresnelfit.fit`): the solver run one compiled step at a time, and what it
found."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import _programs
from .. import fresnel as _fresnel
from .. import lighting as _lighting
from .. import prefilter as _prefilter
from .. import shading as _shading
from ..mesh import Mesh
from . import _stats
from ._params import _natural, _with
from ._problem import (
    L2,
    Huber,
    _check_fit_memory,
    _exponent_range,
    _labels,
    _prepare,
    _Spec,
    _split,
    _tabulated,
    _terms_fn,
    _to_py,
)


@dataclasses.dataclass
class FitResult:
    """What :func:`fit` found.

    ``params``, ``stderr``: ``{name: value}`` in natural units (floats, or arrays for
    per-channel leaves); ``material``: the fitted Material; ``labels``: the flat parameter
    names (``"kd[0]"``, ...) that index ``covariance`` and ``correlation``; ``residuals``: the
    final ``image - observed`` of each view (0 outside the mask); ``loss``: half the sum of
    squared residuals; ``loss_history``: the loss after each iteration (the first entry is
    the start); ``iterations``, ``converged``, ``result`` (optimistix's result message),
    ``wall_time`` (s, compilation included); ``unidentified``: the labels the images do not
    constrain (their ``stderr`` is ``inf``: module docstring); ``residual_rms`` (over the
    fitted pixels and channels), ``noise_rms`` (the images' noise, estimated from them alone)
    and ``misfit`` (the ratio: about 1 when the model explains the images); ``warnings``: what
    a reader must know before trusting the numbers (not converged, unidentified parameters, a
    misfit), in words; with several starts, ``starts``: each start's ``(params, loss,
    converged)`` and ``spread``: the standard deviation of each parameter over the starts that
    converged to the best loss's neighbourhood.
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
    unidentified: list[str] = dataclasses.field(default_factory=list)
    residual_rms: float = math.nan
    noise_rms: float = math.nan
    misfit: float = math.nan
    warnings: list[str] = dataclasses.field(default_factory=list)
    starts: list = dataclasses.field(default_factory=list)
    spread: dict = dataclasses.field(default_factory=dict)

    def interval(self, name: str, level: float = 0.95):
        """The two-sided ``level`` interval of parameter ``name`` (normal approximation)."""
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + level / 2))
        v, s = np.asarray(self.params[name]), np.asarray(self.stderr[name])
        return v - z * s, v + z * s


_TAGS = frozenset()


def _init_state(spec: _Spec, u, problem):
    fn = spec.objective()
    f_struct, aux_struct = jax.eval_shape(fn, u, problem)
    return spec.solver.init(fn, u, problem, {}, f_struct, aux_struct, _TAGS)


@_programs.jit
def _init(spec: _Spec, u, problem):
    """The arrays of the solver's initial state, as a flat list, and the loss at ``u`` (in
    the same program: one compilation fewer on a first fit).  The rest of a state (closures
    over the objective, which no later process could be handed) is made again inside each
    step, so that the steps' arguments and results are arrays and plain values
    (:mod:`fresnelfit._programs` keeps them across processes)."""
    state = jax.tree.leaves(eqx.filter(_init_state(spec, u, problem), eqx.is_array))
    return state, spec.objective()(u, problem)[1]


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
    """Iterate ``spec.solver`` from ``u`` one compiled step at a time, keeping the loss (in
    the images' units: the solver's residual is divided by ``problem.scale``)."""
    units = float(problem.scale) ** 2
    state, loss = _init(spec, u, problem)
    history = [units * float(loss)]
    result = optx.RESULTS.nonlinear_max_steps_reached
    steps = stalled = 0
    for steps in range(1, max_steps + 1):
        # A Gauss-Newton-family state holds the loss at the point its step returns (the last
        # accepted one), so the history costs no extra evaluation; others recompute it.
        u, state, loss, done, res = _step(spec, u, state, problem)
        history.append(units * float(_loss(spec, u, problem) if loss is None else loss))
        if progress is not None:
            progress(steps, history[-1])
        if bool(done):
            result = res
            break
        # The same loss STALLED times running: every step rejected (a noise-free fit at
        # float32's resolution, where no step can meet the tolerances).  The caller's
        # stationarity test then says whether that is a solution.
        stalled = stalled + 1 if history[-1] == history[-2] else 0
        if stalled >= STALLED:
            result = _STALLED_RESULT
            break
    converged = result is not _STALLED_RESULT and bool(result == optx.RESULTS.successful)
    return u, history, steps, converged, _message(result)


#: How many times a fit may tabulate its specular again for the exponent where a solve ended.
_RETABULATIONS = 3


def _retabulated(problem, natural: dict):
    """The problem's environment tabulated again where a solve ended, when its table (a
    :class:`~fresnelfit.prefilter.SpectralTable`, whose bands were chosen for a range of
    exponents) has too few bands at the exponent of ``natural`` (its truncation bound above
    ``TRUNCATION_TOL``), or None when it has enough.  Around that exponent when the spectral
    table serves it, else for every exponent (a PhongTable, or the sum over every texel:
    refused with ``RequestTooLargeError`` when that would not fit in memory)."""
    table = problem.environment.specular_state
    s = natural.get("exponent")
    if not isinstance(table, _prefilter.SpectralTable) or s is None:
        return None
    s = float(np.asarray(s))
    spectral = _prefilter.spectral
    if not np.isfinite(s):
        return None
    served = spectral.MIN_EXPONENT <= s <= _prefilter.MAX_EXPONENT
    if served and spectral.tail(s, table.num_bands) <= spectral.TRUNCATION_TOL:
        return None
    exponents = _exponent_range(s) if served else None
    samples = problem.samples
    channels = problem.observed.shape[-1]
    flat = sum(int(np.size(v)) for v in natural.values())
    args = (int(np.size(samples.mask)), channels, samples.view.shape[0])
    _check_fit_memory(
        f"the fit's specular tabulated again at exponent {s:.4g}",
        *args,
        problem.environment,
        problem.material,
        flat,
        exponents,
    )
    fresh = eqx.tree_at(
        lambda e: e.specular_state, problem.environment, None, is_leaf=lambda x: x is None
    )
    return _tabulated(fresh, problem.material, samples.normal, samples.view, exponents)


#: Steps in a row with the same loss after which a solve stops (:func:`_run`).
STALLED = 10
_STALLED_RESULT = "stalled"


def _message(result) -> str:
    if isinstance(result, str):
        return f"{result}: the loss unchanged over {STALLED} steps"
    for name in ("successful", "nonlinear_max_steps_reached", "nonlinear_divergence", "singular"):
        r = getattr(optx.RESULTS, name, None)
        if r is not None and result == r:
            return name
    return str(result)


def _random_start(params, material, rng) -> dict:
    out = {}
    for p in params:
        shape = np.shape(p.where(material))
        lo = np.asarray(p.lo(material), np.float64)
        if p.name == "k" or (p.name == "ior" and isinstance(material.fresnel, _fresnel.Conductor)):
            x = rng.uniform(0.1, 4.0, shape)
        elif p.name == "ior":
            x = lo * rng.uniform(1.1, 3.0, shape)
        elif p.name == "exponent":
            x = np.exp(rng.uniform(math.log(2.0), math.log(1e3), shape))
        else:  # kd, ks, r0 in (0, 1)
            x = rng.uniform(0.05, 0.95, shape)
        out[p.name] = p.inverse(x, material)
    return out


def _warm_report(spec: _Spec, u, problem, material, x64: bool, context) -> None:
    """Have :func:`_terms` and :func:`_images` compiled for ``problem`` (nothing is run):
    :func:`fit` calls this in a thread while the solve runs, so that on a first fit their
    compilation overlaps the solve's instead of following it.  JAX's configuration is per
    thread: this one takes the caller's 64-bit mode, and warms nothing unless its tracing
    configuration is then the caller's ``context``.  (After a re-tabulation the problem is
    another program's: compiled when called.)"""
    with jax.enable_x64(x64):
        if context is None or _programs.tracing_context() != context:
            return
        fitted = _with(material, spec.params, _natural(u, spec.params, material))
        _terms.warm(spec, u, problem, material)
        _images.warm(spec, fitted, problem)


def _solve_all(spec: _Spec, problem, u0, material, starts, key, max_steps, progress):
    """Every start's solve, then the best one's re-tabulations (:func:`_retabulated`):
    ``(u, history, steps, converged, message, problem, runs)``."""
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
                k: jnp.asarray(v, problem.observed.dtype)
                for k, v in _random_start(params, material, rng).items()
            }
        )
        runs.append(_run(spec, u, problem, max_steps, progress if i == 0 else None))
    best = min(
        range(starts), key=lambda i: runs[i][1][-1] if np.isfinite(runs[i][1][-1]) else np.inf
    )
    u, history, steps, converged, message = runs[best]
    for _ in range(_RETABULATIONS):
        env = _retabulated(problem, _natural(u, params, material))
        if env is None:
            break
        problem = eqx.tree_at(lambda q: q.environment, problem, env)
        u, more, extra, converged, message = _run(spec, u, problem, max_steps, progress)
        history, steps = history + more[1:], steps + extra
    return u, history, steps, converged, message, problem, runs


def fit(
    observed,
    mesh: Mesh,
    cameras,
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
    starts: int = 1,
    key=None,
    progress: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Fit the ``free`` parameters of ``material`` to ``observed`` (module docstring).

    **Arguments:** ``observed``: an image ``[H, W, C]`` or a list (or ``[V, H, W, C]``), with
    ``cameras`` one :class:`~fresnelfit.camera.Camera` or a list of the same length; ``mesh``
    (with normals); ``environment``; ``material``: the initial guess, whose Fresnel model says
    what ``"ior"``/``"r0"``/``"k"`` mean; ``shader``: the shader class,
    :class:`~fresnelfit.shading.Coated` (default) or :class:`~fresnelfit.shading.Plastic`;
    ``mask``: ``[H, W]`` bool per view (default: the pixels the mesh covers fully);
    ``weights``: ``[H, W]`` or ``[H, W, C]`` per view; ``loss``: :class:`L2` ``()``
    (default, or None) or :class:`Huber` ``(delta)`` (default delta 1% of the mean observed value);
    ``supersample``:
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
    if progress is not None and not callable(progress):
        raise TypeError(
            f"progress must be None or a function progress(iteration, loss); got {progress!r}"
        )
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
    )
    params = spec.params
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        # The report's programs compile on another core while the solve runs (a first fit);
        # should that fail, the calls below fail again where it belongs.
        x64, context = bool(jax.config.read("jax_enable_x64")), _programs.tracing_context()
        warm = pool.submit(_warm_report, spec, u0, problem, material, x64, context)
        u, history, steps, converged, message, problem, runs = _solve_all(
            spec, problem, u0, material, starts, key, max_steps, progress
        )
        warm.exception()  # (waits for it)
    natural = _natural(u, params, material)
    fitted = _with(material, params, natural)
    r, jac, d = _terms(spec, u, problem, material)
    units = float(problem.scale)  # the residual and Jacobian in the images' units
    r, jac = np.asarray(r, np.float64) * units, np.asarray(jac, np.float64) * units
    fitted_w = np.asarray(problem.sqrt_w) > 0
    # In float64: a float32 norm overflows at radiance of 1e20 (every column then "unidentified").
    sqrt_w = np.asarray(problem.sqrt_w, np.float64)
    scale = float(np.linalg.norm(sqrt_w * np.asarray(problem.observed, np.float64)))
    if not converged and _stats.stationary(r, jac):
        converged, message = True, f"stationary ({message}: no accepted step to stop on)"
    elif not converged and _stats.resolved(r, scale):
        converged, message = True, f"resolved ({message}: the residual is float32 rounding)"
    n_fitted = int(fitted_w.sum())
    cov, corr, sd, unknown = _stats.covariance(r, jac, d, n_fitted, scale)
    stderr = _split(sd, params, u)
    images = _images(spec, fitted, problem)
    residuals = list(np.asarray((images - problem.observed) * fitted_w))
    labels = _labels(params, u)
    quality = _stats.goodness(residuals, np.asarray(problem.observed), fitted_w)
    unidentified = [lab for lab, bad in zip(labels, unknown, strict=True) if bad]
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
        labels=labels,
        covariance=cov,
        correlation=corr,
        residuals=residuals,
        loss=history[-1],
        loss_history=history,
        iterations=steps,
        converged=converged,
        result=message,
        wall_time=time.perf_counter() - t0,
        unidentified=unidentified,
        residual_rms=quality["residual_rms"],
        noise_rms=quality["noise_rms"],
        misfit=quality["misfit"],
        warnings=_warnings(converged, message, unidentified, quality, n_fitted, len(labels)),
        starts=start_info,
        spread=spread,
    )


def _warnings(converged: bool, message: str, unidentified, quality: dict, n: int, p: int):
    """What a reader of a fit must know before trusting its numbers, in words."""
    out = []
    if not converged:
        out.append(f"the solver did not converge ({message}): the values are where it stopped")
    if n <= p:
        out.append(
            f"only {n} residuals for {p} parameters: nothing is left to estimate the errors "
            "from (the standard errors are NaN)"
        )
    if unidentified:
        out.append(
            f"not identified by the images: {', '.join(unidentified)} (their standard errors "
            "are infinite: the images do not change with them, or only with a combination of "
            "them)"
        )
    if math.isnan(quality["misfit"]):
        out.append(
            "the images' noise could not be estimated (no fitted pixel has its 3x3 "
            "neighbourhood fitted), so nothing says whether the model explains them"
        )
    elif quality["misfit_warning"]:
        out.append(
            f"the model does not explain the images: the residual RMS "
            f"{quality['residual_rms']:.3g} is {quality['misfit']:.2f} times the noise in it "
            f"({quality['noise_rms']:.3g}, estimated from its pixel-to-pixel variation; noise "
            f"alone stays below {quality['misfit_threshold']:.2f} here); the standard errors "
            "understate the error (check the camera, the environment, the model; or the noise "
            "is not white)"
        )
    return out
