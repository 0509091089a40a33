r"""What a fit knows, and how well its model explains the images (for :mod:`fresnelfit.fit`).

**Uncertainty and identifiability.**  At the solution, with ``J`` the Jacobian of the residual
in the unconstrained parameters and ``s^2 = RSS / (n - p)`` the residual variance (``n``
residuals of non-zero weight, ``p`` parameters), the Gauss-Newton covariance is
``Cov_u = s^2 (J^T J)^{-1}``, mapped to natural units through the bijections' derivatives
``D``: ``Cov = D Cov_u D``.  ``J^T J`` is inverted through the singular values of ``J`` with
its columns scaled to unit length (so the test does not depend on the parameters' units):

* a parameter whose column is zero, or so small that a unit step in the solver's coordinates
  (``u``: ``ior = ior_outside + e^u``, ``exponent = e^u``, a logistic for albedos) changes the
  weighted images by less than :data:`SENSITIVITY` of their norm, is **not identified**: the
  images do not change with it (a black environment, a mask on background only, an exponent
  under a constant map, an exponent started at 1e-30), or change less than float32 rendering
  resolves (an exponent's column under a constant map is rounding, measured at 8e-6 of the
  images' norm);
* so is every parameter that takes part (weight above :data:`NULL_WEIGHT`) in a direction
  whose scaled singular value is below :data:`RCOND` of the largest: the images constrain only
  a combination of them (``kd`` times the light, say);
* unidentified parameters get an infinite standard error, NaN covariances and correlations,
  and are listed by name; the others' covariance is that of the identified subspace.

:data:`RCOND` is ``1e-4``: a float32 Jacobian is computed to about ``1e-6`` of its largest
entries, so a direction 1e4 times less constrained than the best one is already indefinite to
a part in a hundred, and its standard error would be at least 1e4 times the best one's.

**Goodness of fit.**  The residual image (fitted minus observed) holds the images' noise and
whatever the model does not explain.  Its white-noise part is estimated from its pixel-to-pixel
variation alone (after Immerkaer, "Fast noise variance estimation", 1996): the response to the
3x3 mask ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` (zero on any locally linear image; white
noise of deviation ``sigma`` gives a response of deviation ``6 sigma``) at the fitted pixels
whose 3x3 neighbourhood is fitted too, as ``1.4826 median |response| / 6`` (the median, so
that the few sharp errors at a wrong silhouette are not taken for noise).  ``misfit = residual
RMS / that estimate`` is about 1 when the residual is white noise (the model explains the
images down to their noise), and larger when the residual holds structure the noise cannot
make: 1.7 to 2 for Schlick fitted to exact images with 1% noise, 7 to 9 for a camera 0.3 units
off, far more on noise-free images (``tests/test_fit_honesty.py``).  Above
:data:`MISFIT_RATIO` a fit warns, unless the residual is below :data:`NEGLIGIBLE` of the images'
RMS (noise-free images of a model that fits to float32 rounding).  The estimate assumes white
noise: a photograph's demosaiced noise is correlated between neighbours, which lowers the
estimate and raises the misfit.  A mask too sparse to hold a fitted 3x3 neighbourhood leaves
the noise, and the misfit, unknown (NaN, and a warning says so).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MISFIT_RATIO",
    "NEGLIGIBLE",
    "NULL_WEIGHT",
    "RCOND",
    "SENSITIVITY",
    "STATIONARY_COSINE",
    "covariance",
    "goodness",
    "noise_rms",
    "stationary",
]

#: Directions below this fraction of the largest scaled singular value are not identified.
RCOND = 1e-4
#: A parameter whose unit step (unconstrained) changes the weighted images by less than this
#: fraction of their norm is not identified (module docstring).
SENSITIVITY = 1e-4
#: A parameter takes part in an unidentified direction when its weight in it exceeds this.
NULL_WEIGHT = 1e-3
#: The misfit (residual RMS over its white-noise estimate) above which a fit warns: white noise
#: reads 1 to within about 10% on a 24^2 view's few hundred pixels (the median's sampling error
#: there is about 5%), so 1.5 is far beyond chance.
MISFIT_RATIO = 1.5
#: A residual RMS below this fraction of the images' RMS is negligible (never a misfit).
NEGLIGIBLE = 1e-4
#: A stalled solve (no accepted step to stop on, as happens at a float32 minimum) counts as
#: converged when the residual is orthogonal to every Jacobian column to this cosine: the
#: first-order optimality condition J^T r = 0 up to float32 rounding.  At a cosine c the
#: parameter is about c sqrt(n) standard errors from the stationary point (n residuals).
STATIONARY_COSINE = 1e-4


def stationary(r, jac) -> bool:
    """Whether ``J^T r = 0`` to :data:`STATIONARY_COSINE` (columns that are zero pass)."""
    r, jac = np.asarray(r, np.float64), np.asarray(jac, np.float64)
    g = np.abs(jac.T @ r)
    scale = np.linalg.norm(jac, axis=0) * np.linalg.norm(r)
    return bool(np.all(g <= STATIONARY_COSINE * scale))


def covariance(r, jac, d, n: int, scale: float):
    """``(cov, corr, stderr, unidentified)`` in natural units (module docstring) from the flat
    residual ``r``, Jacobian ``jac`` ``[n_r, p]`` in the unconstrained parameters and the
    bijections' derivatives ``d`` ``[p]``; ``n`` residuals of non-zero weight; ``scale`` the
    norm of the weighted observed images.  ``unidentified`` is a bool ``[p]``."""
    r, jac, d = (np.asarray(x, np.float64) for x in (r, jac, d))
    p = jac.shape[1]
    # No residual left over the parameters: nothing to estimate the errors from.
    s2 = float(r @ r) / (n - p) if n > p else math.nan
    steps = np.linalg.norm(jac, axis=0)  # what a unit step of each u does to the images
    with np.errstate(divide="ignore", invalid="ignore"):
        norms = steps / np.abs(d)  # the natural-unit columns' norms: dr/dx = (dr/du) / (dx/du)
    unidentified = ~(np.isfinite(norms) & (norms > 0) & (steps >= SENSITIVITY * scale))
    live = np.flatnonzero(~unidentified)
    cov = np.full((p, p), np.nan)
    if live.size:
        # Natural-unit Jacobian columns, scaled to unit length.
        scaled = jac[:, live] / d[live] / norms[live]
        _, sv, vt = np.linalg.svd(scaled, full_matrices=False)
        kept = sv > RCOND * sv[0] if sv.size else np.zeros(0, bool)
        for v in vt[~kept]:
            unidentified[live[np.abs(v) > NULL_WEIGHT]] = True
        vk = vt[kept] / sv[kept, None]
        inner = s2 * (vk.T @ vk) / np.outer(norms[live], norms[live])
        cov[np.ix_(live, live)] = inner
    cov[unidentified, :] = np.nan
    cov[:, unidentified] = np.nan
    diag = np.diag(cov).copy()
    with np.errstate(invalid="ignore"):
        sd = np.where(unidentified, np.inf, np.sqrt(np.maximum(diag, 0)))  # NaN stays NaN
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    np.fill_diagonal(corr, np.where(unidentified, np.nan, 1.0))
    return cov, corr, sd, unidentified


_MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)


def noise_rms(images, weights) -> float:
    """The white-noise estimate of ``images`` ``[V, H, W, C]`` (the residuals) over entries of
    non-zero ``weights`` (module docstring); NaN when no fitted pixel has a fitted 3x3
    neighbourhood."""
    images = np.asarray(images, np.float64)
    inside = np.asarray(weights) > 0
    responses = []
    for img, w in zip(images, inside, strict=True):
        h, wd = img.shape[:2]
        if h < 3 or wd < 3:
            continue
        ok = np.ones((h - 2, wd - 2, img.shape[-1]), bool)
        response = np.zeros((h - 2, wd - 2, img.shape[-1]))
        for i in range(3):
            for j in range(3):
                response += _MASK[i, j] * img[i : h - 2 + i, j : wd - 2 + j]
                ok &= w[i : h - 2 + i, j : wd - 2 + j]
        responses.append(response[ok])
    values = np.concatenate(responses) if responses else np.zeros(0)
    if values.size == 0:
        return math.nan
    return 1.4826 * float(np.median(np.abs(values))) / 6


def goodness(residuals, observed, weights) -> dict:
    """``residual_rms`` (unweighted, over the fitted pixels and channels), ``noise_rms``
    (:func:`noise_rms` of the residuals), ``misfit`` (their ratio; NaN when the noise cannot
    be estimated) and whether it is a misfit (module docstring)."""
    res = np.asarray(residuals, np.float64)
    inside = np.asarray(weights) > 0
    fitted = res[inside]
    residual_rms = float(np.sqrt(np.mean(fitted**2))) if fitted.size else math.nan
    scale = float(np.sqrt(np.mean(np.asarray(observed, np.float64)[inside] ** 2)))
    noise = noise_rms(res, weights)
    if math.isnan(noise):
        misfit = math.nan
    elif noise > 0:
        misfit = residual_rms / noise
    else:
        misfit = math.inf if residual_rms > 0 else 1.0
    plain = bool(misfit > MISFIT_RATIO and residual_rms > NEGLIGIBLE * scale)
    return {
        "residual_rms": residual_rms,
        "noise_rms": noise,
        "misfit": float(misfit),
        "misfit_warning": plain,
    }
