"""``python -m data_synth make``: procedural environments, deterministic collections that resume,
and samples that ``fresnelfit fit`` fits back to their truth (with the JAX and the GL renderer).
"""

from __future__ import annotations

import json
import math
import shutil

import jax
import numpy as np
import pytest

from data_synth import environments
from data_synth.__main__ import main as data_synth_main
from fresnelfit import cli, dataset

SMALL = ["--resolution", "24", "--cube", "8", "--objects", "sphere"]


def _files(root):
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# "room" is data_synth.room baked by render_cube, whose bake tests/test_data_synth.py checks
# (compiling that bake again here would cost ~35 s of the suite's budget).
@pytest.mark.parametrize("name", [k for k in environments.KINDS if k != "room"])
def test_environments_are_finite_positive_maps_of_any_kind(name):
    for kind, res in (("cube", 8), ("dual_paraboloid", 8)):
        m = environments.make(name, jax.random.PRNGKey(3), kind, res)
        assert m.kind == kind
        x = np.asarray(m.levels[0])
        assert np.all(np.isfinite(x)) and x.min() >= 0 and x.max() > 0, (name, kind)


def test_the_sun_and_the_softboxes_carry_their_exact_power():
    key = jax.random.PRNGKey(0)
    sky = environments.sky(key, "cube", 16, sun_elevation=0.5)
    base = environments.sky(key, "cube", 16, sun_elevation=0.5, sun_radiance=0.0)
    omega = np.asarray(sky.solid_angles())[..., None]
    power = float(np.sum(omega * (np.asarray(sky.levels[0]) - np.asarray(base.levels[0]))))
    sun = 2 * math.pi * (1 - math.cos(math.radians(0.27))) * 2.0e4 * 3  # three channels
    assert power == pytest.approx(sun, rel=1e-4)
    studio = environments.studio(key, "latlong", 32, ambient=0.0)
    assert float(np.asarray(studio.levels[0]).min()) == 0.0  # black between the boxes


def test_same_seed_same_bytes_and_an_interrupted_run_resumes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["make", "--n", "2", "--seed", "5", "--environments", "sky,studio", *SMALL]
    assert data_synth_main([*args, "--out", str(a)]) == 0
    assert data_synth_main([*args, "--out", str(b)]) == 0
    assert _files(a) == _files(b)
    manifest = json.loads((a / "manifest.json").read_text())
    assert manifest["format"] == "fresnelfit-dataset-collection" and manifest["version"] == 1
    assert [s["folder"] for s in manifest["samples"]] == ["sample_00000", "sample_00001"]
    # An interrupted run: one sample gone, a temporary left behind; the rerun completes it.
    shutil.rmtree(a / "sample_00001")
    (a / ".sample_00001.tmp").mkdir()
    assert data_synth_main([*args, "--out", str(a)]) == 0
    shutil.rmtree(a / ".sample_00001.tmp")
    assert _files(a) == _files(b)
    # Every sample is a dataset with its truth and a mask per view.
    ds = dataset.read(a / "sample_00000")
    assert ds.truth is not None and ds.masks[0] is not None and ds.masks[0].any()
    assert data_synth_main(["make", "--out", str(a), "--n", "1", "--objects", "cube"]) == 2
    assert data_synth_main(["make", "--out", str(a), "--n", "1", "--resolution", "0"]) == 2


@pytest.mark.parametrize("renderer", ["jax", "gl"])
def test_a_sample_fits_back_to_its_truth(renderer, tmp_path, request, capsys):
    if renderer == "gl":
        request.getfixturevalue("ctx")  # skips (or fails under FRESNELFIT_REQUIRE_GL=1)
    out = tmp_path / "c"
    args = ["make", "--out", str(out), "--n", "1", "--seed", "2", "--renderer", renderer]
    assert data_synth_main([*args, "--environments", "probe", *SMALL]) == 0
    scene = json.loads((out / "sample_00000" / "scene.json").read_text())
    assert scene["environment"].get("specular") == ("chain" if renderer == "gl" else None)
    assert cli.main(["fit", str(out / "sample_00000"), "--out", str(tmp_path / "fit")]) == 0
    capsys.readouterr()
    report = json.loads((tmp_path / "fit" / "report.json").read_text())
    for name, entry in report["params"].items():
        # JAX renders what the fit models (float32 rounding only); GL shades the same formulas
        # on the graphics pipeline (crosscheck: ~1e-5 of the mean), so its truth comes back
        # to 1e-3.
        tol = 1e-4 if renderer == "jax" else 1e-3
        assert abs(entry["value"] / entry["truth"] - 1) < tol, (name, entry)
