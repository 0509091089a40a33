"""Measured-looking Fresnel reflectance curves: exact dielectric reflectance plus noise."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from fresnelfit import fresnel


class ReflectanceCurves(eqx.Module):
    """Reflectance samples of ``B`` dielectrics at ``N`` angles each, with the ground truth.

    ``cos_theta[b, n]`` are the sampled cosines, ``reflectance[b, n]`` the noisy observations,
    ``clean[b, n]`` the noise-free exact reflectance, ``ior[b]`` the true IORs (relative to
    ``ior_outside``) and ``noise_std`` the standard deviation of the additive Gaussian noise.
    """

    cos_theta: Float[Array, "B N"]
    reflectance: Float[Array, "B N"]
    clean: Float[Array, "B N"]
    ior: Float[Array, " B"]
    ior_outside: float = eqx.field(static=True)
    noise_std: float = eqx.field(static=True)


def reflectance_curves(
    key: PRNGKeyArray,
    *,
    ior,
    n_angles: int = 64,
    noise_std: float = 0.0,
    ior_outside: float = 1.0,
    jitter: bool = True,
) -> ReflectanceCurves:
    """Exact reflectance of each IOR in ``ior`` at ``n_angles`` angles of incidence, plus noise.

    Angles are spread evenly in theta over [0, 90) degrees; with ``jitter`` each one is moved by
    up to half a step at random (stratified sampling), so no two curves share angles.  The noise
    is Gaussian with standard deviation ``noise_std`` (observations may leave [0, 1]).
    """
    iors = np.atleast_1d(np.asarray(ior, dtype=np.float64))
    if iors.ndim != 1 or iors.size == 0 or not np.all(np.isfinite(iors)) or np.any(iors <= 0):
        raise ValueError(f"ior must be one or more finite refractive indices > 0; got {ior!r}")
    if not isinstance(n_angles, int) or n_angles < 1:
        raise ValueError(f"n_angles must be a positive integer; got {n_angles!r}")
    if not (np.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a finite number >= 0; got {noise_std!r}")
    if not (np.isfinite(ior_outside) and ior_outside > 0):
        raise ValueError(f"ior_outside must be a finite number > 0; got {ior_outside!r}")
    k_angle, k_noise = jax.random.split(key)
    b = iors.size
    step = (jnp.pi / 2) / n_angles
    theta = (jnp.arange(n_angles, dtype=jnp.float32) + 0.5) * step
    theta = jnp.broadcast_to(theta, (b, n_angles))
    if jitter:
        theta = theta + (jax.random.uniform(k_angle, (b, n_angles), jnp.float32) - 0.5) * step
    cos = jnp.cos(theta)
    nt = jnp.asarray(iors, jnp.float32)
    clean = fresnel.exact(cos, nt[:, None], ior_outside)
    noise = noise_std * jax.random.normal(k_noise, (b, n_angles), jnp.float32)
    return ReflectanceCurves(cos, clean + noise, clean, nt, float(ior_outside), float(noise_std))
