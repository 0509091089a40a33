"""Independent float64 references for Fresnel reflectance.

These use the complex *amplitude* (Fresnel) equations and Snell's law with a complex transmitted
cosine, a different derivation from the lecture's closed form used in ``fresnelfit.fresnel``: total
internal reflection comes out of the complex square root (|r| = 1) instead of an explicit branch.
"""

from __future__ import annotations

import mpmath
import numpy as np


def dielectric_sp(cos_i, ior, ior_outside=1.0):
    """(rs, rp) in float64 from the amplitude equations; ior = n_t, ior_outside = n_i."""
    cos_i = np.asarray(cos_i, dtype=np.float64)
    nt = np.asarray(ior, dtype=np.float64)
    ni = np.asarray(ior_outside, dtype=np.float64)
    sin2 = 1.0 - cos_i**2
    cos_t = np.sqrt((1.0 - (ni / nt) ** 2 * sin2).astype(np.complex128))
    rs = (ni * cos_i - nt * cos_t) / (ni * cos_i + nt * cos_t)
    rp = (nt * cos_i - ni * cos_t) / (nt * cos_i + ni * cos_t)
    return np.abs(rs) ** 2, np.abs(rp) ** 2


def dielectric(cos_i, ior, ior_outside=1.0):
    rs, rp = dielectric_sp(cos_i, ior, ior_outside)
    return 0.5 * (rs + rp)


def conductor(cos_i, eta, k):
    """Unpolarized reflectance from vacuum onto complex IOR n = eta + i k (float64)."""
    cos_i = np.asarray(cos_i, dtype=np.float64)
    n = np.asarray(eta, dtype=np.float64) + 1j * np.asarray(k, dtype=np.float64)
    sin2 = 1.0 - cos_i**2
    root = np.sqrt(n * n - sin2)  # = n cos_t, principal branch: Im >= 0, a decaying wave
    rs = (cos_i - root) / (cos_i + root)
    rp = (n * n * cos_i - root) / (n * n * cos_i + root)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def dielectric_mp(cos_i, ior, ior_outside=1.0, dps=40):
    """The same amplitude equations in mpmath at ``dps`` digits (inputs taken as exact)."""
    with mpmath.workdps(dps):
        c = mpmath.mpf(cos_i)
        nt, ni = mpmath.mpf(ior), mpmath.mpf(ior_outside)
        cos_t = mpmath.sqrt(mpmath.mpc(1 - (ni / nt) ** 2 * (1 - c * c)))
        rs = (ni * c - nt * cos_t) / (ni * c + nt * cos_t)
        rp = (nt * c - ni * cos_t) / (nt * c + ni * cos_t)
        return (abs(rs) ** 2 + abs(rp) ** 2) / 2


def conductor_mp(cos_i, eta, k, dps=40):
    with mpmath.workdps(dps):
        c = mpmath.mpf(cos_i)
        n = mpmath.mpc(eta, k)
        root = mpmath.sqrt(n * n - (1 - c * c))
        rs = (c - root) / (c + root)
        rp = (n * n * c - root) / (n * n * c + root)
        return (abs(rs) ** 2 + abs(rp) ** 2) / 2


def backward_error_tol(ref, cos_i, params, *, ulps, eps, floor):
    """Tolerance for comparing a finite-precision evaluation with the float64 reference ``ref``.

    A backward-stable evaluation returns the exact value for inputs perturbed by a few ulps; the
    tolerance is therefore the largest change of the reference over the corners of that
    perturbation box (relative size ``ulps * eps`` in every input), plus an absolute ``floor``
    for the rounding of the output itself.  Far from the critical angle this is ~``floor``;
    next to it, where R has a square-root kink, it grows as the problem's conditioning demands.
    """
    base = ref(cos_i, *params)
    worst = np.zeros_like(base)
    delta = ulps * eps
    args = [np.asarray(cos_i, dtype=np.float64)] + [np.asarray(p, dtype=np.float64) for p in params]
    n = len(args)
    for corner in range(3**n):
        signs = [((corner // 3**j) % 3) - 1 for j in range(n)]
        pert = [a * (1 + s * delta) for a, s in zip(args, signs, strict=True)]
        pert[0] = np.clip(pert[0], 0.0, 1.0)
        worst = np.maximum(worst, np.abs(ref(pert[0], *pert[1:]) - base))
    return worst + floor


class PhongReference:
    """The prefiltered Phong value's definition (:mod:`fresnelfit.prefilter`) in float64 for
    one map: ``P(q) = sum_i Omega_i L_i max(0, q . d_i)^s / sum_i Omega_i max(0, q . d_i)^s``
    over every texel, with the map's texel directions normalized in float64 and the exact
    solid angles; ``mean`` is the map's mean ``|L|`` per channel.  ``derivative(q, s)`` is
    ``dP/ds`` from the same sums (``sum w L log c / sum w - P sum w log c / sum w``)."""

    def __init__(self, m):
        d = np.asarray(m.texel_directions(), np.float64).reshape(-1, 3)
        self.d = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.omega = np.asarray(m._solid_angles(*m.resolution), np.float64).reshape(-1)
        self.radiance = np.asarray(m.levels[0], np.float64).reshape(-1, m.channels)
        self.mean = self.omega @ np.abs(self.radiance) / self.omega.sum()

    def _weights(self, q, s):
        """Per chunk of 512 lookups: ``(rows, w, log c)``, the weights scaled by each row's
        largest (their ratio is what matters) and the log cosines (0 below the horizon)."""
        q = np.asarray(q, np.float64)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        with np.errstate(divide="ignore"):
            log_omega = np.log(self.omega)  # -inf outside a disk's domain: weight 0
        for a in range(0, len(q), 512):
            c = q[a : a + 512] @ self.d.T
            logc = np.log(np.where(c > 0, c, 1.0))
            logw = np.where(c > 0, s * logc, -np.inf) + log_omega
            yield slice(a, a + 512), np.exp(logw - logw.max(axis=1, keepdims=True)), logc

    def __call__(self, q, s):
        out = np.empty((len(q), self.radiance.shape[1]))
        for rows, w, _ in self._weights(q, s):
            out[rows] = (w @ self.radiance) / w.sum(axis=1, keepdims=True)
        return out

    def derivative(self, q, s):
        out = np.empty((len(q), self.radiance.shape[1]))
        for rows, w, logc in self._weights(q, s):
            den = w.sum(axis=1, keepdims=True)
            wl = w * logc
            p = (w @ self.radiance) / den
            out[rows] = (wl @ self.radiance) / den - p * wl.sum(axis=1, keepdims=True) / den
        return out
