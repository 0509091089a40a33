"""The data of one fit (:mod:`fresnelfit.fit`): the samples the mesh covers in every view, the
residual, the memory a fit needs, and the solver's static parts."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree

from .. import lighting as _lighting
from .. import prefilter as _prefilter
from .. import render as _render
from .. import shading as _shading
from .._validate import check_memory
from ..mesh import Mesh
from ._params import _check_free, _check_images, _natural, _Param, _with

#: The names ``free`` accepts, by where they live.
FREE = ("kd", "ks", "exponent", "ior", "r0", "k")


class L2(eqx.Module):
    """The least-squares loss: half the sum of the weighted squared residuals (the default)."""


class Huber(eqx.Module):
    """Huber's loss: quadratic within ``delta`` of the image, linear beyond, so that outliers
    (specular highlights the model misses, dead pixels) weigh less.  ``delta`` in the images'
    units; None (default): 1% of the mean absolute observed value (each entry's own in
    :func:`~fresnelfit.fit.fit_batch`)."""

    delta: float | None = None

    def __check_init__(self):
        d = self.delta
        if d is None:
            return
        if isinstance(d, bool) or not isinstance(d, int | float | np.number):
            raise TypeError(f"Huber's delta must be a positive number or None; got {d!r}")
        if not (np.isfinite(d) and d > 0):
            raise ValueError(f"Huber's delta must be a positive number; got {d!r}")


def _check_shader(shader) -> type:
    """A shader class of :mod:`fresnelfit.shading` (``Coated``, ``Plastic``)."""
    if isinstance(shader, type) and issubclass(shader, _shading.AbstractShader):
        return shader
    if isinstance(shader, str) and shader in ("coated", "plastic"):
        raise TypeError(
            f"shader takes the shader class, not a string: shader=shading.{shader.title()} "
            f"instead of shader={shader!r}"
        )
    raise TypeError(
        "shader must be a shader class of fresnelfit.shading (shading.Coated, "
        f"shading.Plastic); got {shader!r}"
    )


def _check_loss(loss):
    """The loss object (None: :class:`L2`)."""
    if loss is None:
        return L2()
    if isinstance(loss, L2 | Huber):
        return loss
    if isinstance(loss, str) and loss in ("l2", "huber"):
        name = "L2" if loss == "l2" else "Huber"
        raise TypeError(
            f"loss takes a loss object, not a string: loss=fit.{name}() instead of "
            f"loss={loss!r} (Huber(delta) takes the delta)"
        )
    raise TypeError(f"loss must be fit.L2() or fit.Huber(delta=None); got {loss!r}")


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


class _Problem(eqx.Module):
    """The data of one fit (the ``args`` of the residual): the ``M`` samples the mesh covers,
    all views together (:func:`fresnelfit.render.covered` of the views'
    :func:`~fresnelfit.render.view_samples`: grid ``[V, kH, kW]``), targets ``[V, H, W, C]``,
    sqrt weights, environment (tabulated at the samples' reflection directions when its
    specular strategy gains from it) and base material.  ``scale`` (:func:`_residual_scale`)
    divides the residual, so that the solver's tolerances are relative to the images' own
    scale."""

    samples: _render.ViewSamples
    observed: jax.Array  # [V, H, W, C]
    sqrt_w: jax.Array  # [V, H, W, C]
    environment: _lighting.Environment
    material: _shading.Material
    huber_delta: jax.Array | None
    scale: jax.Array

    def images(self, shader) -> jax.Array:
        """The render pipeline's stages 2 and 3 on the covered samples:
        ``resolve(shade(samples, shader), 0)``, ``[V, H, W, C]`` (what
        :func:`fresnelfit.render.render` gives per view, at the covered samples' cost)."""
        return _render.resolve(_render.shade(self.samples, shader), 0.0)


#: The covered samples of a fit are padded to a multiple of this many: fits of other objects
#: (or views) at the same image size then share one compilation.
SAMPLE_BUCKET = 2048


def _huber(r, d):
    """``sign(r) sqrt(2 huber_d(r))``, written so that it is differentiable everywhere: ``r``
    itself where ``|r| <= d`` (the square root of ``r^2`` has an infinite derivative at 0,
    where every masked pixel's residual is), ``sign(r) sqrt(d (2 |r| - d))`` beyond (its
    argument kept at ``d`` where that branch is not taken, so that its derivative there is
    finite and ``where`` passes no NaN on).  Continuous with its first derivative at ``d``."""
    a = jnp.abs(r)
    inner = a <= d
    safe = jnp.where(inner, d, a)
    return jnp.where(inner, r, jnp.sign(r) * jnp.sqrt(d * (2 * safe - d)))


def _residual_fn(params: tuple[_Param, ...], shader_cls):
    def residual(u, problem: _Problem):
        material = _with(problem.material, params, _natural(u, params, problem.material))
        images = problem.images(shader_cls(material, problem.environment))
        # sqrt(w) / scale first: it is about 1 / the images' size, so the product stays in
        # float32's range whatever the radiance's unit (sqrt(w) * image could overflow).
        r = (problem.sqrt_w / problem.scale) * (images - problem.observed)
        if problem.huber_delta is not None:
            r = _huber(r, problem.huber_delta / problem.scale)
        # The fit's precision (the observed images'): under JAX's 64-bit mode a float32 fit's
        # constants (the mesh's, the map's) would otherwise promote it.
        return r.astype(problem.observed.dtype)

    return residual


def _residual_scale(sqrt_w, observed) -> float:
    """The RMS of the weighted observed images over the fitted entries (1 where they are all
    0), computed on the host in float64 after dividing by their largest absolute value, so
    that no square overflows or underflows (radiance in units of 1e-30 to 1e30 alike).  The
    residual is divided by it: the default solver's absolute tolerance would otherwise stop
    at once on images of small values or weights (radiance in units of 1e-6, weights of
    1e-12), reporting the start as converged.  The covariance and the misfit do not depend
    on it; losses are reported in the images' units."""
    sqrt_w = np.asarray(sqrt_w, np.float64)
    fitted = sqrt_w > 0
    weighted = np.abs(np.where(fitted, sqrt_w * np.asarray(observed, np.float64), 0.0))
    peak = float(np.max(weighted, initial=0.0))
    if not (np.isfinite(peak) and peak > 0):
        return 1.0
    return peak * float(np.sqrt(np.sum((weighted / peak) ** 2) / max(int(np.sum(fitted)), 1)))


def _default_delta(images) -> float:
    """The default Huber delta: 1% of the mean absolute observed value (float64)."""
    return 0.01 * float(np.mean(np.abs(np.asarray(images, np.float64))))


def _check_delta(delta, images, where: str = "observed") -> float:
    """:class:`Huber`'s ``delta`` (checked by the class), or the default for ``images``
    (refused when it is 0)."""
    if delta is not None:
        return float(delta)
    delta = _default_delta(images)
    if not (np.isfinite(delta) and delta > 0):
        raise ValueError(
            f"Huber's delta: the default (1% of the mean observed value) is {delta} for "
            f"{where}, which is all zero; pass a positive delta, Huber(delta)"
        )
    return delta


def _exact_specular(env, material) -> bool:
    return isinstance(env.specular_strategy, _lighting.ExactPhong) and material.exponent is not None


def _exponent_range(s: float) -> tuple[float, float]:
    """The exponents a fit's table serves from the exponent ``s`` (its start, or where a
    solve ended): a factor of 2 either way, within ``(0, MAX_EXPONENT]``."""
    return (s / 2, min(2 * s, _prefilter.MAX_EXPONENT))


def _tabulated(environment, material, normal, view, exponents=None):
    """``environment`` with its exact Phong sum tabulated at the samples' reflection
    directions (:meth:`~fresnelfit.lighting.Environment.with_lookups`, for the exponents
    ``exponents``; the strategy picks the table) when that is what the shader evaluates; else
    as it is."""
    if not _exact_specular(environment, material):
        return environment
    r = _render.shaded.reflections(normal, view)
    return environment.with_lookups(r, exponents=exponents)


def _fit_exponents(material, params) -> tuple[float, float] | None:
    """The exponent range a fit of ``params`` from ``material`` tabulates for: around the
    start when the exponent is free, the exponent itself when it is fixed."""
    if material.exponent is None:
        return None
    s = float(material.exponent)
    return _exponent_range(s) if any(p.name == "exponent" for p in params) else (s, s)


#: Bytes a fit holds per (covered sample, texel) pair when it sums the exact Phong lobe (or the
#: exact irradiance) over every texel at each iteration: the solver's linearization keeps the
#: sum's intermediates (measured, LM and 3 parameters: 11.7 x 4 bytes per pair at the peak of a
#: step, 413k samples x 384 texels); and when a PhongTable holds it (8 per pair, as
#: lighting.TABLE_BYTES counts, once while made and once kept).
_BYTES_PER_PAIR = {"sum": 48, "table": 16}


#: Bytes per covered sample besides (its normal, view, index; the shader's working set under
#: forward-mode derivatives, about 100 floats measured), and per supersample kept while the
#: views are set up (position, normal, view, mask, background, fragments).
_BYTES_PER_COVERED, _BYTES_PER_SAMPLE = 512, 64


_MEMORY_HINT = (
    "fit fewer or smaller views, a smaller supersample, a smaller environment map "
    "(envmap.resample) or specular=lighting.ChainPhong()"
)


def _fit_bytes(
    samples: int, channels: int, covered=None, env=None, material=None, p=0, exponents=None
) -> float:
    """The estimated working set of one fit: the views' ``samples`` alone (before
    rasterizing), or with the ``covered`` samples, the environment's strategies and ``p`` flat
    parameters."""
    nbytes = samples * (_BYTES_PER_SAMPLE + 4 * channels)
    if covered is not None:
        texels = int(np.count_nonzero(np.asarray(env.map.solid_angles()) > 0))
        pairs = 0
        if _exact_specular(env, material):
            kind, bands = _lighting._exact_table(env.map, covered, exponents)
            if kind == "spectral":
                nbytes += _prefilter.spectral.table_bytes(covered, bands, channels)
            else:
                pairs += _BYTES_PER_PAIR["table" if kind == "table" else "sum"]
        if isinstance(env.irradiance_strategy, _lighting.BruteIrradiance):
            pairs += _BYTES_PER_PAIR["sum"]
        residuals = samples * channels  # an upper bound of the pixels' residuals
        nbytes += covered * (_BYTES_PER_COVERED + pairs * texels) + 24 * residuals * (p + 1)
    return nbytes


def _check_fit_memory(what: str, *args) -> None:
    """Refuse (:class:`~fresnelfit._validate.RequestTooLargeError`) a fit whose estimated
    working set (:func:`_fit_bytes` of ``args``) exceeds the memory available, before
    allocating it."""
    check_memory(_fit_bytes(*args), what, hint=_MEMORY_HINT)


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
    tabulate_for_start=True,
):
    """The fit's ``(spec, problem, u0)``; ``tabulate_for_start``: tabulate the specular for
    the exponents around the start (:func:`_exponent_range`; a batch, whose entries may end
    anywhere, passes False: a table for every exponent, as before)."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a fresnelfit.mesh.Mesh; got {type(mesh).__name__}")
    if not isinstance(environment, _lighting.Environment):
        raise TypeError(
            "environment must be a fresnelfit.lighting.Environment; got "
            f"{type(environment).__name__}"
        )
    if not isinstance(material, _shading.Material):
        raise TypeError(
            f"material must be a fresnelfit.shading.Material; got {type(material).__name__}"
        )
    shader_cls, loss = _check_shader(shader), _check_loss(loss)
    params = _check_free(free, material)
    shader_cls(material, environment)  # checks the material suits the shader (Plastic: IOR)
    if mesh.normals is None:
        raise ValueError("mesh needs normals to be shaded (mesh.vertex_normals)")
    images, cams, masks, wts = _check_images(observed, cameras, environment, mask, weights)
    dtype = images[0].dtype
    h, w, c = images[0].shape
    k = _render.scene.check_supersample(supersample)
    what = f"a fit of {len(cams)} view(s) of {h}x{w} pixels, supersample {k}"
    _check_fit_memory(what, len(cams) * k * k * h * w, c)
    exponents = _fit_exponents(material, params) if tabulate_for_start else None
    if exponents is not None and _exact_specular(environment, material):
        # What the table takes from the map alone is made while the views are rasterized.
        environment.prepare_lookups(exponents=exponents)
    kw = {}
    if len(cams) > 1:  # the views share one compiled rasterizer
        clips = [cam.project(mesh.vertices) for cam in cams]
        kw = _render.samples.shared_capacities(clips, mesh.faces, (k * h, k * w), kw)
    scene = _render.Scene(mesh, shader_cls(material, environment))
    views, sqrt_w = [], []
    for i, cam in enumerate(cams):
        s = _render.view_samples(scene, cam, (h, w), supersample=k, **kw)
        views.append(s)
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
    if isinstance(loss, Huber):
        delta = jnp.asarray(_check_delta(loss.delta, np.stack(images)), dtype)
    # Only the covered samples are shaded, padded to a multiple of SAMPLE_BUCKET, so that
    # views of other objects at the same image size reuse the compiled steps.
    samples = _render.covered(views, bucket=SAMPLE_BUCKET)
    n_params = sum(int(np.size(p.where(material))) for p in params)
    grid = int(np.size(samples.mask))
    _check_fit_memory(
        what, grid, c, samples.view.shape[0], environment, material, n_params, exponents
    )
    environment = _tabulated(environment, material, samples.normal, samples.view, exponents)
    observed, weights = jnp.asarray(np.stack(images)), jnp.asarray(np.stack(sqrt_w), dtype)
    scale = jnp.asarray(_residual_scale(weights, observed), dtype)
    problem = _Problem(samples, observed, weights, environment, material, delta, scale)
    spec = _Spec(params, shader_cls, _check_solver(solver))
    u0 = {p.name: jnp.asarray(p.inverse(p.where(material), material), dtype) for p in params}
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


class _Spec(eqx.Module):
    """What a fit's compiled functions depend on besides the data: the free parameters, the
    shader class (static: hashable and equal across calls) and the solver, a pytree whose
    arrays (``optimistix.GaussNewton``'s learning rate, say) are arguments of the compiled
    functions like the data's and whose other leaves are static.  So ``eqx.filter_jit``
    compiles each structure once per process, whatever the solver holds; and the static parts
    pickle (a module-level shader class and solver), so a later process loads what an earlier
    one compiled (:mod:`fresnelfit._programs`)."""

    params: tuple[_Param, ...] = eqx.field(static=True)
    shader_cls: type = eqx.field(static=True)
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


def _flat(u: dict, params) -> tuple[jax.Array, Callable]:
    """``u`` as one vector in the order of ``params`` (the order of ``labels``; a dict would
    ravel in sorted-key order), and the map back to a dict."""
    flat, unravel = ravel_pytree([u[p.name] for p in params])
    return flat, lambda v: dict(zip((p.name for p in params), unravel(v), strict=True))


def _terms_fn(residual, params, material):
    """``terms(u, problem) -> (r, J, D)``: the flat residual, its Jacobian in the flat
    unconstrained parameters (in ``params`` order) and the bijections' derivatives."""

    def terms(u, problem):
        flat, unravel = _flat(u, params)
        r_of = lambda v: residual(unravel(v), problem).ravel()  # noqa: E731
        d = _flat({q.name: q.derivative(u[q.name], material) for q in params}, params)[0]
        return r_of(flat), jax.jacfwd(r_of)(flat), d

    return terms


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
