"""Fits that say when they know nothing (fresnelfit.fit): unidentified parameters get an
infinite standard error and are named, a model that does not explain the images is flagged by
its misfit against the images' own noise, fit and fit_batch agree, both precisions work, memory
is estimated before anything large is allocated, and bad arguments get clear errors.

A 24^2 view of a coated sphere under a small cube keeps each fit to a second or two; the truth
is fresnelfit's own render (independent references are tests/test_fit_references.py's).
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import optimistix as optx
import pytest

from fresnelfit import _validate, camera, envmap, fit, fresnel, lighting, mesh, render, shading
from fresnelfit.fit import _stats

RES = (24, 24)
TRUTH = shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6))
GUESS = shading.Material(0.3, 1.0, 30.0, fresnel.Dielectric(1.4))


def _cam(eye=(0.3, 0.5, 2.8)):
    return camera.Camera.look_at(eye, (0, 0, 0), (0, 1, 0), 0.75, 1.0, 0.1, 10.0)


def _sky():
    d = np.asarray(envmap.CubeMap(np.zeros((6, 8, 8, 1), np.float32)).texel_directions())
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sun = 3 * np.exp(12 * (d @ [0.4, 0.8, 0.45] - 1))[..., None]
    sky = 0.4 + 0.6 * (d[..., 1:2] > 0) + sun
    tint = np.random.default_rng(0).uniform(0.9, 1.1, (6, 8, 8, 3))
    return envmap.CubeMap((sky * tint).astype(np.float32))


@pytest.fixture(scope="module")
def scene():
    env, sphere = lighting.Environment(_sky()), mesh.uv_sphere(16, 32)
    image = np.asarray(render.render(render.Scene(sphere, shading.Coated(TRUTH, env)), _cam(), RES))
    return env, sphere, image


def test_a_fit_the_images_determine_names_nothing(scene):
    env, sphere, image = scene
    result = fit.fit(image, sphere, _cam(), env, GUESS)
    assert result.converged and result.unidentified == [] and result.warnings == []
    assert all(0 < s < 1e-3 for s in result.stderr.values())
    # Noise-free data of the fitted model: what is left is float32 rounding, far below the
    # images' scale (no misfit warning, whatever its ratio to the rounding's own roughness).
    assert result.residual_rms < 1e-6 * float(np.sqrt(np.mean(image**2)))


def test_a_black_environment_identifies_nothing(scene):
    _, sphere, image = scene
    black = lighting.Environment(envmap.CubeMap(np.zeros((6, 8, 8, 3), np.float32)))
    result = fit.fit(image, sphere, _cam(), black, GUESS, free=("ior", "kd"))
    assert result.unidentified == ["ior", "kd"]
    assert result.stderr == {"ior": math.inf, "kd": math.inf}
    lo, hi = result.interval("ior")
    assert lo == -math.inf and hi == math.inf
    assert np.all(np.isnan(result.covariance))
    assert any("not identified" in w for w in result.warnings)


def test_a_mask_on_background_only_identifies_nothing(scene):
    env, sphere, image = scene
    mask = np.zeros(RES, bool)
    mask[0, 0] = True  # a corner the sphere does not cover
    result = fit.fit(image, sphere, _cam(), env, GUESS, free=("ior", "kd"), mask=mask)
    assert result.unidentified == ["ior", "kd"] and math.isinf(result.stderr["kd"])


def test_an_exponent_that_changes_nothing_is_not_identified(scene):
    _, sphere, _ = scene
    # Under a constant map every normalized lobe integrates to the same value: the images say
    # nothing of the exponent (its Jacobian column is float32 rounding), all of IOR and kd.
    const = lighting.Environment(envmap.CubeMap(np.ones((6, 8, 8, 3), np.float32)))
    scene_ = render.Scene(sphere, shading.Coated(TRUTH, const))
    image = np.asarray(render.render(scene_, _cam(), RES))
    result = fit.fit(image, sphere, _cam(), const, GUESS)
    assert result.unidentified == ["exponent"]
    assert math.isinf(result.stderr["exponent"])
    assert abs(result.params["ior"] - 1.6) < 1e-4 and result.stderr["ior"] < 1e-3


def test_a_start_the_solver_cannot_move_is_not_identified_and_flagged(scene):
    env, sphere, image = scene
    stuck = shading.Material(0.3, 1.0, 1e-30, fresnel.Dielectric(1.4))
    result = fit.fit(image, sphere, _cam(), env, stuck)
    assert "exponent" in result.unidentified and math.isinf(result.stderr["exponent"])
    assert result.misfit > 10 and any("does not explain" in w for w in result.warnings)


def test_rank_deficient_combinations_are_not_identified():
    # Two columns that are one column (kd times the light, say): neither is identified; the
    # third, independent one keeps its Gauss-Newton standard error.
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 200))
    jac = np.stack([a, 2 * a, b], axis=1)
    r = rng.normal(scale=0.01, size=200)
    cov, corr, sd, unknown = _stats.covariance(r, jac, np.ones(3), 200, scale=10.0)
    assert unknown.tolist() == [True, True, False]
    assert math.isinf(sd[0]) and math.isinf(sd[1])
    # b's error is that of the model with the degenerate pair merged into one column (the
    # identified subspace), computed here by a plain inverse.
    s2 = r @ r / (200 - 3)
    merged = np.stack([a, b], axis=1)
    want = math.sqrt(s2 * np.linalg.inv(merged.T @ merged)[1, 1])
    assert sd[2] == pytest.approx(want, rel=1e-9)
    assert np.isnan(cov[0, 2]) and corr[2, 2] == 1.0
    # Full rank, with the bijections' derivatives: the plain Gauss-Newton formula.
    jac, d = rng.normal(size=(200, 3)), np.array([0.5, 3.0, 1e-2])
    cov, _, sd, unknown = _stats.covariance(r, jac, d, 200, scale=10.0)
    want = (r @ r / 197) * np.linalg.inv(jac.T @ jac) * np.outer(d, d)
    assert not unknown.any() and np.allclose(cov, want, rtol=1e-9)


def test_misfit_is_about_one_for_the_right_model_and_large_for_a_wrong_one(scene):
    env, sphere, image = scene
    sigma = 0.01 * float(image.mean())
    noisy = image + np.random.default_rng(3).normal(0, sigma, image.shape)
    right = fit.fit(noisy.astype(np.float32), sphere, _cam(), env, GUESS)
    # The residual of the right model is the noise itself: white, read to about 10% from a
    # 24^2 view's few hundred pixels.
    assert 0.8 < right.misfit < 1.25 and right.noise_rms == pytest.approx(sigma, rel=0.2)
    assert right.warnings == []
    # Schlick's curve is not exact Fresnel's: under 1% noise its residual holds structure the
    # noise cannot make (measured 1.7 to 2.0 over three noise draws).
    schlick = shading.Material(0.3, 1.0, 30.0, fresnel.Schlick.from_ior(1.4))
    approx = fit.fit(noisy.astype(np.float32), sphere, _cam(), env, schlick, free=("r0", "kd"))
    assert approx.misfit > 1.5 and any("does not explain" in w for w in approx.warnings)
    # The camera 0.3 units off: a confident-looking fit that the images contradict (7 to 9).
    wrong = fit.fit(noisy.astype(np.float32), sphere, _cam((0.3, 0.5, 3.1)), env, GUESS)
    assert wrong.misfit > 5 and any("does not explain" in w for w in wrong.warnings)
    # The chained specular interpolates the lobe: exact data are not its model either.
    chain = lighting.Environment(env.map, specular=lighting.ChainPhong())
    chained = fit.fit(image, sphere, _cam(), chain, GUESS)
    assert chained.misfit > 3 and any("does not explain" in w for w in chained.warnings)


@pytest.mark.parametrize("case", ["zero image", "black environment", "normal"])
def test_fit_and_fit_batch_agree(scene, case):
    env, sphere, image = scene
    free = ("ior", "kd")
    if case == "zero image":
        image = np.zeros_like(image)
    elif case == "black environment":
        env = lighting.Environment(envmap.CubeMap(np.zeros((6, 8, 8, 3), np.float32)))
    one = fit.fit(image, sphere, _cam(), env, GUESS, free=free, max_steps=30)
    batch = fit.fit_batch(image[None], sphere, _cam(), env, GUESS, free=free, max_steps=30)
    assert bool(batch.converged[0]) == one.converged
    assert [lab for lab, u in zip(batch.labels, batch.unidentified[0], strict=True) if u] == (
        one.unidentified
    )
    for name in free:
        s1, sb = one.stderr[name], float(batch.stderr[name][0])
        assert (math.isinf(s1) and math.isinf(sb)) or sb == pytest.approx(s1, rel=1e-3)
    # (On a zero image the residual's noise is float32 rounding, which the two paths round
    # differently: 0.1% apart in the ratio.)
    assert float(batch.misfit[0]) == pytest.approx(one.misfit, rel=1e-2)


@pytest.mark.x64
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fitting_works_with_64_bit_mode_on(scene, dtype):
    env, sphere, image = scene
    result = fit.fit(image.astype(dtype), sphere, _cam(), env, GUESS)
    assert result.converged
    assert abs(result.params["ior"] - 1.6) < 1e-4 and abs(result.params["kd"] - 0.35) < 1e-4
    batch = fit.fit_batch(image.astype(dtype)[None], sphere, _cam(), env, GUESS)
    assert bool(batch.converged[0]) and abs(float(batch.params["kd"][0]) - 0.35) < 1e-4


def test_memory_is_estimated_before_allocating(scene, monkeypatch):
    # Each request would need a few times the limit set here (not more: were the estimate
    # broken, the test must not exhaust the machine).
    env, sphere, image = scene
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(256 * 2**20))
    with pytest.raises(_validate.RequestTooLargeError, match="supersample 24"):
        fit.fit(image, sphere, _cam(), env, GUESS, supersample=24)  # about 0.8 GiB
    # 500 views: refused from their sample count alone, before any is rasterized.
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(16 * 2**20))
    with pytest.raises(_validate.RequestTooLargeError, match="500 view"):
        fit.fit([image] * 500, sphere, [_cam()] * 500, env, GUESS)
    # A batch holds all its fits at once (per device).
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(300 * 2**20))
    with pytest.raises(_validate.RequestTooLargeError, match="batch of 64 fits"):
        fit.fit_batch(np.stack([image] * 64), sphere, _cam(), env, GUESS)


def test_bad_arguments_get_clear_errors(scene):
    env, sphere, image = scene
    cam = _cam()
    with pytest.raises(ValueError, match="at least one device"):
        fit.fit_batch(image[None], sphere, cam, env, GUESS, devices=[])
    with pytest.raises(TypeError, match="list of jax devices"):
        fit.fit_batch(image[None], sphere, cam, env, GUESS, devices="cpu")
    with pytest.raises(ValueError, match="at least one image"):
        fit.fit_batch(image[None][:0], sphere, cam, env, GUESS)
    with pytest.raises(TypeError, match="progress must be None or a function"):
        fit.fit(image, sphere, cam, env, GUESS, progress="yes")
    as_bytes = (np.clip(image, 0, 1) * 255).astype(np.uint8)
    with pytest.raises(TypeError, match="floating-point radiance; got dtype uint8"):
        fit.fit(as_bytes, sphere, cam, env, GUESS)
    with pytest.raises(TypeError, match="floating-point radiance"):
        fit.fit_batch(as_bytes[None], sphere, cam, env, GUESS)
    for bad in (np.full(RES, 0.4), np.where(np.eye(24, dtype=bool), np.nan, 1.0)):
        with pytest.raises(ValueError, match=r"mask.0. must be bool or hold only 0 and 1"):
            fit.fit(image, sphere, cam, env, GUESS, mask=bad)
    with pytest.raises(TypeError, match=r"mask.0. must be bool"):
        fit.fit(image, sphere, cam, env, GUESS, mask=np.full(RES, "no"))
    with pytest.raises(TypeError, match=r"weights.0. must be numbers"):
        fit.fit(image, sphere, cam, env, GUESS, weights=np.full(RES, "1"))
    with pytest.raises(TypeError, match="Huber's delta must be a positive number"):
        fit.Huber("0.1")
    with pytest.raises(TypeError, match=r"loss=fit.Huber\(\) instead of loss='huber'"):
        fit.fit(image, sphere, cam, env, GUESS, loss="huber")
    # The default delta is each entry's own (1% of its mean): none for an all-zero entry.
    zero = np.zeros_like(image)
    with pytest.raises(ValueError, match=r"Huber's delta: the default .* for observed\[1\]"):
        fit.fit_batch(np.stack([image, zero]), sphere, cam, env, GUESS, loss=fit.Huber())
    with pytest.raises(ValueError, match="all zero; pass a positive delta"):
        fit.fit(zero, sphere, cam, env, GUESS, loss=fit.Huber())
    d = jax.devices()[0]
    with pytest.raises(ValueError, match=r"devices\[1\] .* is listed twice"):
        fit.fit_batch(image[None], sphere, cam, env, GUESS, devices=[d, d])
    # 0/1 numbers are a mask like bools.
    ones = np.ones(RES)
    assert fit.fit(image, sphere, cam, env, GUESS, mask=ones, max_steps=1).iterations == 1


def test_the_cli_prints_what_the_fit_does_not_know(tmp_path, scene, capsys):
    from fresnelfit import cli
    from fresnelfit import io as fio
    from fresnelfit.io import dataset

    _, _, image = scene
    path = tmp_path / "env.exr"
    fio.write_envmap(path, envmap.CubeMap(np.zeros((6, 8, 8, 3), np.float32)), "cube_strip")
    ds = dataset.write(
        tmp_path / "ds",
        [image],
        [_cam()],
        mesh={"generator": "uv_sphere", "args": {"n_lat": 16, "n_lon": 32}},
        environment=path,
        guess=GUESS,
    )
    code = cli.main(["fit", str(ds), "--free", "ior,kd", "--max-steps", "5"])
    out = capsys.readouterr().out
    assert code in (0, 1)
    assert "not identified" in out and "warning: not identified by the images: ior, kd" in out
    assert "misfit" in out
    # Strict JSON: an infinite standard error is null, never Infinity.
    text = (ds / "fit" / "report.json").read_text()
    report = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in report.json"))
    assert report["params"]["ior"]["stderr"] is None and report["unidentified"] == ["ior", "kd"]


def test_the_noise_estimate_reads_white_noise_and_ignores_sparse_edges():
    # The estimator itself, on a linear ramp plus white noise: exact to its sampling error
    # (the median of 62^2 responses: about 2%), also with a few sharp steps (a silhouette
    # error) that a mean would take for noise.
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:64, 0:64]
    ramp = (0.3 + 0.004 * xx + 0.002 * yy)[None, ..., None]
    everywhere = np.ones(ramp.shape, bool)
    for sigma in (1e-3, 1e-2):
        noisy = ramp + rng.normal(0, sigma, ramp.shape)
        assert _stats.noise_rms(noisy, everywhere) == pytest.approx(sigma, rel=0.06)
        stepped = noisy.copy()
        stepped[0, 30:34] += 0.5  # four rows of 64 (6%) jump by 50 sigma or more
        assert _stats.noise_rms(stepped, everywhere) == pytest.approx(sigma, rel=0.15)
    assert _stats.noise_rms(ramp, everywhere) < 1e-12  # a linear image holds no noise
    assert jax.numpy.isnan(_stats.noise_rms(ramp, np.zeros(ramp.shape, bool)))


def test_small_radiance_or_weights_do_not_stop_the_solver_at_its_start(scene):
    # The residual is divided by the images' own scale: an absolute tolerance would otherwise
    # end the first iteration on radiance in units of 1e-6, or weights of 1e-12.
    env, sphere, image = scene
    tiny = lighting.Environment(envmap.CubeMap(np.asarray(env.map.faces) * 1e-6))
    for result in (
        fit.fit(image * 1e-6, sphere, _cam(), tiny, GUESS),
        fit.fit(image, sphere, _cam(), env, GUESS, weights=np.full(RES, 1e-12)),
    ):
        assert result.converged and result.iterations > 3
        assert abs(result.params["ior"] - 1.6) < 1e-4 and abs(result.params["kd"] - 0.35) < 1e-4
    batch = fit.fit_batch((image * 1e-6)[None], sphere, _cam(), tiny, GUESS)
    assert abs(float(batch.params["ior"][0]) - 1.6) < 1e-4
    assert float(batch.loss[0]) < 1e-20  # reported in the images' units


def test_a_sparse_mask_leaves_the_misfit_unknown_not_infinite(scene):
    env, sphere, image = scene
    noisy = image + np.random.default_rng(4).normal(0, 0.01 * image.mean(), image.shape)
    checker = (np.add.outer(np.arange(24), np.arange(24)) % 2 == 0) & (image[..., 0] > 0)
    result = fit.fit(noisy.astype(np.float32), sphere, _cam(), env, GUESS, mask=checker)
    assert math.isnan(result.misfit) and math.isnan(result.noise_rms)
    assert not any("does not explain" in w for w in result.warnings)
    assert any("noise could not be estimated" in w for w in result.warnings)
    assert abs(result.params["ior"] - 1.6) < 0.02  # a good fit all the same
    # One pixel, three channels, three parameters: no residual left to estimate errors from.
    one = np.zeros(RES, bool)
    one[12, 12] = True
    single = fit.fit(image, sphere, _cam(), env, GUESS, mask=one, max_steps=5)
    assert not any(math.isfinite(v) for v in single.stderr.values())  # NaN, or inf if unknown
    assert any("only 3 residuals for 3 parameters" in w for w in single.warnings)


def _with_outliers(image):
    """``image`` with four covered pixels of the 24^2 view 0.5 too bright (about 1.3 times
    the mean covered value: specks, a hot pixel)."""
    out = image.copy()
    for i, j in ((8, 10), (12, 13), (15, 16), (16, 9)):
        out[i, j] += 0.5
    return out


def test_a_huber_fit_reaches_the_truth_and_down_weights_outliers(scene):
    env, sphere, image = scene
    # Noise-free images: the recovery bounds of tests/test_fit.py.
    clean = fit.fit(image, sphere, _cam(), env, GUESS, loss=fit.Huber())
    assert clean.converged and clean.iterations > 3 and clean.warnings == []
    assert abs(clean.params["ior"] - 1.6) < 1e-4 and abs(clean.params["kd"] - 0.35) < 1e-4
    assert abs(clean.params["exponent"] / 40 - 1) < 1e-3
    # Four outliers pull L2 0.046 off in IOR and 0.0097 in kd (measured); Huber bounds each
    # one's pull by the delta (1% of the mean value), measured 2.3e-4 and 5e-5 off: a tenth
    # of L2's error leaves a margin of 20.
    bad = _with_outliers(image)
    l2 = fit.fit(bad, sphere, _cam(), env, GUESS)
    huber = fit.fit(bad, sphere, _cam(), env, GUESS, loss=fit.Huber())
    assert huber.converged
    for name, truth in (("ior", 1.6), ("kd", 0.35)):
        assert abs(huber.params[name] - truth) < 0.1 * abs(l2.params[name] - truth), name


def test_fit_batch_under_huber_reports_what_fit_does(scene):
    env, sphere, image = scene
    # Two entries of different brightness: each takes its own default delta (1% of its mean).
    bright = shading.Material(0.7, 1.0, 40.0, fresnel.Dielectric(1.6))
    other = np.asarray(
        render.render(render.Scene(sphere, shading.Coated(bright, env)), _cam(), RES)
    )
    entries = np.stack([_with_outliers(image), _with_outliers(other)])
    kw = dict(free=("ior", "kd"), loss=fit.Huber(), max_steps=20)
    batch = fit.fit_batch(entries, sphere, _cam(), env, GUESS, **kw)
    for i, entry in enumerate(entries):
        one = fit.fit(entry, sphere, _cam(), env, GUESS, **kw)
        # The same steps in another order of float32 operations (measured: 1e-6 of the
        # values, 1e-5 of the misfit); the loss is the Huber loss of each entry's own delta.
        for name in ("ior", "kd"):
            assert float(batch.params[name][i]) == pytest.approx(one.params[name], rel=1e-4)
        assert float(batch.loss[i]) == pytest.approx(one.loss, rel=1e-3)
        assert float(batch.residual_rms[i]) == pytest.approx(one.residual_rms, rel=1e-3)
        assert float(batch.misfit[i]) == pytest.approx(one.misfit, rel=1e-3)


def test_a_solver_holding_arrays_fits(scene):
    # GaussNewton's line search holds its learning rate as a JAX array: it is passed to the
    # compiled steps as an argument (the solver is a pytree), not hashed.
    env, sphere, image = scene
    solver = optx.GaussNewton(rtol=1e-5, atol=1e-7)
    one = fit.fit(image, sphere, _cam(), env, GUESS, solver=solver, max_steps=30)
    assert one.converged and one.warnings == []
    assert abs(one.params["ior"] - 1.6) < 1e-4 and abs(one.params["kd"] - 0.35) < 1e-4
    batch = fit.fit_batch(image[None], sphere, _cam(), env, GUESS, solver=solver, max_steps=30)
    # (Undamped Gauss-Newton at a noise-free minimum steps about in float32 rounding; its own
    # test may or may not stop there, so only the values are checked.)
    assert abs(float(batch.params["ior"][0]) - 1.6) < 1e-4
    assert abs(float(batch.params["kd"][0]) - 0.35) < 1e-4


@pytest.fixture(scope="module")
def noisy_fit(scene):
    env, sphere, image = scene
    noisy = image + np.random.default_rng(5).normal(0, 0.01 * image.mean(), image.shape)
    noisy = noisy.astype(np.float32)
    return noisy, fit.fit(noisy, sphere, _cam(), env, GUESS)


@pytest.mark.parametrize("unit", [1e20, 1e-20])
def test_radiance_in_huge_or_tiny_units_fits_as_in_unit_one(scene, noisy_fit, unit):
    # The residual's scale is computed in float64 (float32 squares overflow at 1e20 and
    # underflow at 1e-20), the residual divided by it before anything can overflow.
    env, sphere, _ = scene
    noisy, base = noisy_fit
    scaled = lighting.Environment(envmap.CubeMap(np.asarray(env.map.faces) * np.float32(unit)))
    result = fit.fit((noisy * unit).astype(np.float32), sphere, _cam(), scaled, GUESS)
    assert result.converged and result.iterations > 3
    assert result.unidentified == [] and result.warnings == base.warnings == []
    for name, value in base.params.items():
        # float32 rounding of other numbers along the same path (measured: 1e-5 of the values)
        assert result.params[name] == pytest.approx(value, rel=1e-4), name
        # (the standard errors: the same, from a float32 Jacobian rounded along another path)
        assert result.stderr[name] == pytest.approx(base.stderr[name], rel=1e-2), name
    assert result.misfit == pytest.approx(base.misfit, rel=1e-3)
    assert result.residual_rms == pytest.approx(unit * base.residual_rms, rel=1e-3)


def test_white_noise_alone_rarely_warns_on_any_view_size():
    # The right model's residual is the noise (its misfit equals that of the plain noise on
    # the mask to 0.024, measured): 400 draws of white noise on discs covering as much of 8^2,
    # 16^2 and 32^2 views as the test sphere does.  The threshold rises on small views: a
    # fixed 1.2 warned on 20% of 10000 draws on the sphere's 8^2 mask, 1.5 on 3.3%; this one
    # on 0.11% there, 0.02% at 16^2, none at 32^2; 1% of 400 draws allows for chance.
    rng = np.random.default_rng(11)
    for n in (8, 16, 32):
        yy, xx = np.mgrid[0:n, 0:n] + 0.5 - n / 2
        disc = np.hypot(yy, xx) < 0.47 * n
        w = np.broadcast_to(disc.reshape(n, n, 1), (1, n, n, 3))
        warned = [
            _stats.goodness(rng.normal(size=w.shape) * w, w, w)["misfit_warning"]
            for _ in range(400)
        ]
        assert np.mean(warned) <= 0.01, (n, np.mean(warned))
    # A large view keeps the floor: structure of 0.66 noise deviations (misfit 1.2) warns.
    assert _stats.misfit_threshold(10**6) == _stats.MISFIT_RATIO == 1.2


def test_small_model_errors_warn_and_the_right_model_does_not():
    """The audit's cases on a 32^2 view (uv_sphere(16, 32), the sky, 1% noise of the mean
    covered value, noise seeds 0 to 3): exact-Fresnel images fitted with Schlick (seed 1 read
    1.500, just under the old threshold of 1.5) and with the camera 0.04 units off (seed 2:
    1.249, its lowest), while the right model read 0.985 to 1.05.  Here the threshold is its
    floor, 1.2: 1818 responses, over which the right model's misfit spreads by 0.038 (at most
    1.15 in 10000 draws of noise)."""
    env, sphere = lighting.Environment(_sky()), mesh.uv_sphere(16, 32)
    res = (32, 32)
    image = np.asarray(render.render(render.Scene(sphere, shading.Coated(TRUTH, env)), _cam(), res))
    mask = np.asarray(
        render.view_samples(
            render.Scene(sphere, attributes=np.ones((sphere.vertices.shape[0], 1))), _cam(), res
        ).mask
    ).reshape(res)
    sigma = 0.01 * float(image[mask].mean())
    draws = [
        (image + np.random.default_rng(seed).normal(0, sigma, image.shape)).astype(np.float32)
        for seed in range(4)
    ]
    schlick = shading.Material(0.3, 1.0, 30.0, fresnel.Schlick.from_ior(1.4))
    approx = fit.fit(draws[1], sphere, _cam(), env, schlick, free=("r0", "exponent", "kd"))
    off = fit.fit(draws[2], sphere, _cam((0.34, 0.5, 2.8)), env, GUESS)
    for wrong in (approx, off):
        assert any("does not explain" in w for w in wrong.warnings), wrong.misfit
    for noisy in draws:
        right = fit.fit(noisy, sphere, _cam(), env, GUESS)
        assert right.warnings == [], right.misfit


def test_a_solve_stops_once_no_step_helps(scene):
    """Tolerances no step can meet (0): once the noise-free fit is down to float32 rounding
    every step is rejected, so the solve stops after STALLED unchanged losses instead of
    running to max_steps (measured: 26 steps instead of 100), and converged says so because
    the residual is rounding (``resolved``)."""
    import optimistix as optx

    from fresnelfit.fit import _solve, _stats

    env, sphere, image = scene
    strict = optx.LevenbergMarquardt(rtol=0.0, atol=0.0)
    result = fit.fit(image, sphere, _cam(), env, GUESS, solver=strict, max_steps=100)
    assert result.iterations < 50, result.iterations
    assert result.loss_history[-_solve.STALLED - 1 :] == [result.loss] * (_solve.STALLED + 1)
    assert result.converged and "stalled" in result.result, result.result
    assert result.params["ior"] == pytest.approx(1.6, rel=1e-5)
    assert result.params["exponent"] == pytest.approx(40.0, rel=1e-5)
    # Rounding-sized residuals resolve, larger ones do not.
    r = np.random.default_rng(0).normal(size=1000)
    scale = float(np.linalg.norm(r)) / 1e-6
    assert _stats.resolved(r, scale) and not _stats.resolved(r, scale * 1e-2)
