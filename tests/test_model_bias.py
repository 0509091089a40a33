"""The Fresnel-model bias study (fresnelfit.model_bias): a control pair (render and fit with
the same model) must recover the truth, and Schlick's approximation must show the bias it is
known to have; the table and plot are written."""

from __future__ import annotations

import numpy as np

from fresnelfit import camera, envmap, fresnel, mesh, shading
from fresnelfit.model_bias import model_bias


def test_control_recovers_the_truth_and_schlick_shows_its_bias(tmp_path):
    rng = np.random.default_rng(2)
    d = np.asarray(envmap.CubeMap(np.zeros((6, 8, 8, 1), np.float32)).texel_directions())
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    sky = 0.4 + 0.6 * (d[..., 1:2] > 0) + 3 * np.exp(12 * (d @ [0.4, 0.8, 0.45] - 1))[..., None]
    env = shading.Environment(
        envmap.CubeMap((sky * rng.uniform(0.9, 1.1, (6, 8, 8, 3))).astype(np.float32))
    )
    cam = camera.Camera(
        camera.look_at((0.3, 0.5, 2.8), (0, 0, 0), (0, 1, 0)), camera.perspective(0.75, 1, 0.1, 10)
    )
    study = model_bias(
        env,
        pairs=(("exact", "exact"), ("exact", "schlick")),
        iors=(1.5, 2.5),
        exponents=(32.0,),
        mesh=mesh.uv_sphere(16, 32),
        camera=cam,
        resolution=(32, 32),
    )
    assert len(study.rows) == 4 and all(r.converged for r in study.rows)
    for r in study.rows:
        if r.fit_model == "exact":  # the control: noise-free data of the fitted model
            assert abs(r.bias("ior")) < 1e-4 and abs(r.bias("exponent")) < 1e-3, r
            assert abs(r.bias("kd")) < 1e-4 and r.residual < 1e-4, r
        else:
            # Schlick cannot match the exact curve at every angle: a residual is left, and the
            # R0 it recovers is off (it trades R0 against the grazing rise).
            assert r.residual > 1e-4, r
            assert abs(r.bias("r0")) > 1e-3, r
            # Consistent columns: the reported IOR is the R0's.
            assert abs(r.r0_fit - float(fresnel.r0_from_ior(r.ior_fit))) < 1e-6
    table = study.to_markdown()
    assert table.count("\n") == 2 + 4 and "| exact | schlick | 2.50 |" in table
    png = study.plot(tmp_path / "bias.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
