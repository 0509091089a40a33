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
make: on a 32^2 view with 1% noise (8 noise draws each), 1.37 to 1.58 for Schlick fitted to
exact-Fresnel images, 1.16 to 1.34 for a camera 0.04 units off; 7 to 9 for one 0.3 units off,
far more on noise-free images (``tests/test_fit_honesty.py``).

**When a fit warns.**  The right model's misfit is the ratio of two estimates of the same
noise.  It does not depend on the scene or the noise level, only on how many 3x3 responses
``m`` the estimate has: its standard deviation is ``1.6 / sqrt(m)`` (:data:`NOISE_SPREAD`;
measured over 16 noise draws of fits of three scenes (four at 48^2), views 16^2 to 48^2, noise
0.3%, 1% and 3%, whose misfits equal those of the plain noise on their masks to 0.024, and over
4000 draws of white noise on each mask, views 8^2 to 64^2; a 32^2 view of a sphere has ``m``
about 1800, a 16^2 one 360).  A fit warns above :func:`misfit_threshold`: :data:`MISFIT_RATIO`
(1.2), or :data:`MISFIT_SIGMAS` (4.5) standard deviations above 1 on a view so small that this
is more (1.24 at 24^2, 1.38 at 16^2, 2.0 at 8^2).  White noise alone then warned in 0.11% of
10000 draws on an 8^2 view, 0.02% on a 16^2 one and never from 24^2 up (a fixed 1.2 would:
20% at 8^2, 1.75% at 16^2, 0.03% at 24^2); and never when the residual is below
:data:`NEGLIGIBLE` of the images' RMS (noise-free images of a model that fits to float32
rounding).  On 32^2 views the right model reached 1.07 at most in 48 fits (1.15 in 10000
draws of noise); Schlick warned in 8 of 8 draws, the camera 0.04 off in 7 (its lowest, 1.16,
is within the noise's reach).  An error the noise hides cannot be told from it by any
threshold: the same two under 3% noise read 0.95 to 1.13.  The estimate assumes white
noise: a photograph's demosaiced noise is correlated between neighbours, which lowers the
estimate and raises the misfit.  A mask too sparse to hold a fitted 3x3 neighbourhood leaves
the noise, and the misfit, unknown (NaN, and a warning says so).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MISFIT_RATIO",
    "MISFIT_SIGMAS",
    "NEGLIGIBLE",
    "NOISE_SPREAD",
    "NULL_WEIGHT",
    "RCOND",
    "RESOLVED",
    "SENSITIVITY",
    "STATIONARY_COSINE",
    "covariance",
    "goodness",
    "misfit_threshold",
    "noise_rms",
    "resolved",
    "stationary",
]

#: Directions below this fraction of the largest scaled singular value are not identified.
RCOND = 1e-4
#: A parameter whose unit step (unconstrained) changes the weighted images by less than this
#: fraction of their norm is not identified (module docstring).
SENSITIVITY = 1e-4
#: A parameter takes part in an unidentified direction when its weight in it exceeds this.
NULL_WEIGHT = 1e-3
#: The misfit (residual RMS over its white-noise estimate) above which a fit warns, at the
#: least (:func:`misfit_threshold`: more on small views).  Measured (module docstring): the
#: right model's misfit does not depend on the scene or the noise level (0.3% to 3%); its
#: largest value in 48 fits per view size was 1.15 at 16^2, 1.11 at 24^2, 1.07 at 32^2 and
#: 1.04 at 48^2 (1.15 at 32^2 in 10000 draws of white noise), while at 32^2 and 1% noise a
#: camera 0.04 units off reads 1.16 to 1.34 and Schlick on exact-Fresnel images 1.37 to 1.58
#: (the old 1.5 missed all of the first and 3 of 8 of the second).
MISFIT_RATIO = 1.2
#: The right model's misfit has a standard deviation of ``NOISE_SPREAD / sqrt(m)`` over ``m``
#: noise responses (the median of ``m`` correlated 3x3 responses; measured 1.58 to 1.63 over
#: views of 48 to 7866 responses).
NOISE_SPREAD = 1.6
#: How many of those standard deviations above 1 a misfit must be to warn on a small view
#: (white noise exceeded it in 0.11% of 10000 draws at 8^2, 0.02% at 16^2, never from 24^2).
MISFIT_SIGMAS = 4.5
#: A residual RMS below this fraction of the images' RMS is negligible (never a misfit).
NEGLIGIBLE = 1e-4
#: A stalled solve (no accepted step to stop on, as happens at a float32 minimum) counts as
#: converged when the residual is orthogonal to every Jacobian column to this cosine: the
#: first-order optimality condition J^T r = 0 up to float32 rounding.  At a cosine c the
#: parameter is about c sqrt(n) standard errors from the stationary point (n residuals).
STATIONARY_COSINE = 1e-4
#: A stalled solve also counts as converged when its residual is this small against the
#: weighted images (64 float32 units of roundoff: what rendering in float32 leaves of an
#: exact model; measured 4e-7 on noise-free fits under real probes).
RESOLVED = 2.0**-18


def resolved(r, scale: float) -> bool:
    """Whether the residual's norm is at most :data:`RESOLVED` of the weighted images' norm
    ``scale``: the model reproduces the images to float32 rounding, so no step can improve
    it (a noise-free fit ends there, its steps rejected; its rounding residual is not
    orthogonal to the Jacobian, so :func:`stationary` cannot tell)."""
    return bool(np.linalg.norm(np.asarray(r, np.float64)) <= RESOLVED * scale)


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


def _responses(images, weights) -> np.ndarray:
    """The 3x3 responses of ``images`` ``[V, H, W, C]`` at the entries of non-zero ``weights``
    whose 3x3 neighbourhood has non-zero weights too."""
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
    return np.concatenate(responses) if responses else np.zeros(0)


def _noise_of(values) -> float:
    if values.size == 0:
        return math.nan
    return 1.4826 * float(np.median(np.abs(values))) / 6


def noise_rms(images, weights) -> float:
    """The white-noise estimate of ``images`` ``[V, H, W, C]`` (the residuals) over entries of
    non-zero ``weights`` (module docstring); NaN when no fitted pixel has a fitted 3x3
    neighbourhood."""
    return _noise_of(_responses(images, weights))


def misfit_threshold(responses: int) -> float:
    """The misfit above which a fit whose noise was estimated from ``responses`` 3x3 responses
    warns: :data:`MISFIT_RATIO`, or :data:`MISFIT_SIGMAS` standard deviations of the right
    model's misfit above 1 where that is more (small views: 1.38 at 360 responses, a 16^2 view
    of a sphere; 2.0 at 48, an 8^2 one)."""
    spread = NOISE_SPREAD / math.sqrt(max(responses, 1))
    return max(MISFIT_RATIO, 1.0 + MISFIT_SIGMAS * spread)


def goodness(residuals, observed, weights) -> dict:
    """``residual_rms`` (unweighted, over the fitted pixels and channels), ``noise_rms``
    (:func:`noise_rms` of the residuals), ``misfit`` (their ratio; NaN when the noise cannot
    be estimated), the ``misfit_threshold`` for the number of responses the noise was
    estimated from, and whether the misfit is above it (module docstring)."""
    res = np.asarray(residuals, np.float64)
    inside = np.asarray(weights) > 0
    fitted = res[inside]
    residual_rms = float(np.sqrt(np.mean(fitted**2))) if fitted.size else math.nan
    scale = float(np.sqrt(np.mean(np.asarray(observed, np.float64)[inside] ** 2)))
    responses = _responses(res, weights)
    noise = _noise_of(responses)
    if math.isnan(noise):
        misfit = math.nan
    elif noise > 0:
        misfit = residual_rms / noise
    else:
        misfit = math.inf if residual_rms > 0 else 1.0
    threshold = misfit_threshold(responses.size)
    plain = bool(misfit > threshold and residual_rms > NEGLIGIBLE * scale)
    return {
        "residual_rms": residual_rms,
        "noise_rms": noise,
        "misfit": float(misfit),
        "misfit_threshold": threshold,
        "misfit_warning": plain,
    }
