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

**Goodness of fit.**  The noise level of the observed images is estimated from the images
alone, without the model (Immerkaer, "Fast noise variance estimation", 1996): the mean absolute
response to the 3x3 mask ``[[1, -2, 1], [-2, 4, -2], [1, -2, 1]]`` over the fitted pixels
whose 3x3 neighbourhood is fitted too, times ``sqrt(pi / 2) / 6``.  It is unbiased for white
Gaussian noise on a locally linear image; shading's curvature and edges add to it, so it can
only overstate the noise.  ``misfit = residual RMS / noise estimate`` is then about 1 when the
model explains the images down to their noise, and much larger when it does not (the wrong
camera, a prefiltered chain's interpolated lobe, another Fresnel model); :data:`MISFIT_RATIO`
is the level at which the fit warns, unless the residual is also below :data:`NEGLIGIBLE` of
the images' RMS (noise-free images of a model that fits to float32 rounding).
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
#: The misfit (residual RMS over the images' noise estimate) above which a fit warns.
MISFIT_RATIO = 3.0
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
    s2 = float(r @ r) / max(n - p, 1)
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
    sd = np.where(unidentified, np.inf, np.sqrt(np.maximum(np.nan_to_num(diag, nan=0.0), 0)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    np.fill_diagonal(corr, np.where(unidentified, np.nan, 1.0))
    return cov, corr, sd, unidentified


_MASK = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float64)


def noise_rms(images, weights) -> float:
    """The noise estimate of ``images`` ``[V, H, W, C]`` over pixels of non-zero ``weights``
    (module docstring); NaN when no fitted pixel has a fitted 3x3 neighbourhood."""
    images = np.asarray(images, np.float64)
    inside = np.asarray(weights) > 0
    total, count = 0.0, 0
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
        total += float(np.abs(response[ok]).sum())
        count += int(ok.sum())
    if count == 0:
        return math.nan
    return math.sqrt(math.pi / 2) / 6 * total / count


def goodness(residuals, observed, weights) -> dict:
    """``residual_rms`` (unweighted, over the fitted pixels and channels), ``noise_rms``
    (:func:`noise_rms`), ``misfit`` (their ratio) and whether it is a misfit (module
    docstring)."""
    res = np.asarray(residuals, np.float64)
    inside = np.asarray(weights) > 0
    fitted = res[inside]
    residual_rms = float(np.sqrt(np.mean(fitted**2))) if fitted.size else math.nan
    scale = float(np.sqrt(np.mean(np.asarray(observed, np.float64)[inside] ** 2)))
    noise = noise_rms(observed, weights)
    with np.errstate(invalid="ignore", divide="ignore"):
        misfit = residual_rms / noise if noise > 0 else math.inf if residual_rms > 0 else 0.0
    plain = bool(
        misfit > MISFIT_RATIO and residual_rms > NEGLIGIBLE * scale and np.isfinite(residual_rms)
    )
    return {
        "residual_rms": residual_rms,
        "noise_rms": noise,
        "misfit": float(misfit),
        "misfit_warning": plain,
    }
