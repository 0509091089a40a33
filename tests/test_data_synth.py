"""data_synth generators: ground truth is what they claim, noise has the stated statistics."""

from __future__ import annotations

import fresnel_reference as ref
import jax
import numpy as np
import pytest

import data_synth


def test_reflectance_curves_clean_is_exact_fresnel():
    data = data_synth.reflectance_curves(jax.random.key(0), ior=[1.33, 1.5, 2.4], n_angles=50)
    assert data.cos_theta.shape == data.reflectance.shape == (3, 50)
    assert data.cos_theta.dtype == np.float32
    np.testing.assert_array_equal(data.reflectance, data.clean)  # noise_std = 0
    want = ref.dielectric(np.asarray(data.cos_theta), np.asarray(data.ior)[:, None])
    np.testing.assert_allclose(data.clean, want, atol=1e-6)  # float32 evaluation, see fresnel
    # Stratified angles: one per equal step of theta in [0, 90) degrees.
    theta = np.degrees(np.arccos(np.asarray(data.cos_theta)))
    np.testing.assert_array_equal(
        np.floor(theta / (90 / 50)), np.broadcast_to(np.arange(50), (3, 50))
    )


def test_reflectance_curves_noise_statistics_and_determinism():
    key = jax.random.key(7)
    data = data_synth.reflectance_curves(key, ior=np.full(40, 1.5), n_angles=250, noise_std=0.01)
    resid = np.asarray(data.reflectance - data.clean)
    # 10^4 Gaussian samples: the sample std is within 5% of 0.01 with overwhelming probability
    # (its relative standard error is 1/sqrt(2 * 10^4) = 0.7%) and the mean within 5 sigma.
    assert np.std(resid) == pytest.approx(0.01, rel=0.05)
    assert abs(np.mean(resid)) < 5 * 0.01 / np.sqrt(resid.size)
    again = data_synth.reflectance_curves(key, ior=np.full(40, 1.5), n_angles=250, noise_std=0.01)
    np.testing.assert_array_equal(again.reflectance, data.reflectance)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"ior": [1.5, -1.0]}, "ior must be"),
        ({"ior": 1.5, "n_angles": 0}, "n_angles"),
        ({"ior": 1.5, "noise_std": -0.1}, "noise_std"),
        ({"ior": 1.5, "ior_outside": 0.0}, "ior_outside"),
    ],
)
def test_reflectance_curves_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        data_synth.reflectance_curves(jax.random.key(0), **kwargs)
