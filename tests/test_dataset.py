"""Fitting datasets (fresnelfit.io.dataset, data_synth.datasets) and ``fresnelfit fit``.

A synthetic dataset is written by data_synth, read back and checked field by field; every kind
of malformed dataset must raise a DatasetError naming the file and the field, before anything
is fitted or written; the console script fits a noise-free dataset to its truth and writes its
report and images.
"""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest
from test_cli import _console_script

from data_synth import datasets
from fresnelfit import cli, fresnel, shading
from fresnelfit import io as fio
from fresnelfit.io import dataset

TRUTH = shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6))
# The bundled probe holds 12 tiny negative texels; reading it says so, which is not under test.
pytestmark = pytest.mark.filterwarnings("ignore::fresnelfit.io.NegativeRadianceWarning")


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """One noise-free 2-view 32^2 dataset (the truth above), written once."""
    return datasets.sphere(tmp_path_factory.mktemp("ds") / "sphere", TRUTH, views=2, resolution=32)


def _copy(src, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _edit(root, change):
    path = root / "scene.json"
    scene = json.loads(path.read_text())
    change(scene)
    path.write_text(json.dumps(scene))


def test_written_dataset_reads_back(synthetic):
    ds = dataset.read(synthetic)
    assert len(ds.images) == len(ds.cameras) == 2
    assert ds.images[0].shape == (32, 32, 3) and ds.images[0].dtype == np.float32
    assert ds.shader == "coated" and ds.supersample == 1 and ds.masks == [None, None]
    # The cameras are data_synth's, to float32 (the JSON holds their float32 values).
    for cam, ref in zip(ds.cameras, datasets.orbit_cameras(2), strict=True):
        np.testing.assert_array_equal(np.asarray(cam.view), np.asarray(ref.view))
        np.testing.assert_array_equal(np.asarray(cam.projection), np.asarray(ref.projection))
    assert float(ds.truth.kd) == pytest.approx(0.35) and float(ds.truth.exponent) == 40.0
    assert isinstance(ds.truth.fresnel, fresnel.Dielectric)
    assert float(ds.truth.fresnel.ior) == pytest.approx(1.6)
    assert ds.envmap.kind == "cube" and ds.envmap.resolution == (16, 16)
    # The images are the sphere: covered pixels lit, the corners background.
    assert np.all(ds.images[0][0, 0] == 0) and np.all(ds.images[0][16, 16] > 0)


def test_write_refuses_an_existing_folder_and_leaves_nothing_on_failure(synthetic, tmp_path):
    ds = dataset.read(synthetic)
    with pytest.raises(FileExistsError, match="overwrite"):
        dataset.write(synthetic, ds.images, ds.cameras, mesh={}, environment="x.exr")
    target = tmp_path / "new"
    with pytest.raises(FileNotFoundError, match="environment map"):
        dataset.write(target, ds.images, ds.cameras, mesh={}, environment=tmp_path / "none.exr")
    # A mesh the reader refuses fails the read-back check: nothing is left, not even a temp.
    with pytest.raises(dataset.DatasetError, match=r"mesh\.generator"):
        dataset.write(
            target,
            ds.images,
            ds.cameras,
            mesh={"generator": "teapot"},
            environment=synthetic / "environment.exr",
        )
    assert list(tmp_path.iterdir()) == []


def _set(path, value):
    def change(scene):
        *keys, last = path
        d = scene
        for k in keys:
            d = d[k]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value

    return change


MALFORMED = [
    (_set(["format"], "other"), "scene.json: format: expected 'fresnelfit-dataset'"),
    (_set(["views", 1, "view"], [[1, 0, 0], [0, 1, 0]]), r"views\[1\]\.view: expected a 4x4"),
    (_set(["views", 0, "projection", 2, 1], "x"), r"views\[0\]\.projection\[2\]\[1\]: expected a"),
    (_set(["views", 0, "image"], "missing.exr"), r"views\[0\]\.image: no file 'missing.exr'"),
    (_set(["views", 0, "image"], "../escape.exr"), r"views\[0\]\.image: .* outside the dataset"),
    (_set(["views"], []), "views: expected at least one view"),
    (_set(["environment", "file"], KeyError), "environment.file: missing"),
    (_set(["mesh"], KeyError), r"scene\.json: mesh: missing"),
    (_set(["mesh"], {"generator": "uv_sphere", "args": {"n_lat": 1}}), "mesh.args"),
    (_set(["truth", "fresnel", "model"], "glass"), "truth.fresnel.model: expected one of"),
    (_set(["truth", "kd"], -0.1), r"truth.kd: expected a number >= 0"),
    (_set(["shader"], "phong"), "shader: expected one of"),
    (_set(["supersample"], 0), "supersample: expected an integer from 1 to 64"),
]


@pytest.mark.parametrize("change,message", MALFORMED)
def test_malformed_datasets_name_the_file_and_field(synthetic, tmp_path, change, message):
    root = _copy(synthetic, tmp_path)
    _edit(root, change)
    with pytest.raises(dataset.DatasetError, match=message) as info:
        dataset.read(root)
    assert str(root / "scene.json") in str(info.value) or "scene.json" in str(info.value)


def test_malformed_files_are_named(synthetic, tmp_path):
    root = _copy(synthetic, tmp_path)
    (root / "scene.json").write_text("{not json")
    with pytest.raises(dataset.DatasetError, match=r"scene\.json: not valid JSON"):
        dataset.read(root)
    with pytest.raises(dataset.DatasetError, match=r"no scene\.json"):
        dataset.read(tmp_path)
    root = _copy(synthetic, tmp_path / "b")
    fio.write_exr(root / "view_001.exr", np.zeros((16, 32, 3), np.float32))
    with pytest.raises(dataset.DatasetError, match=r"views\[1\]\.image: view_001.exr is \[16"):
        dataset.read(root)
    (root / "view_001.exr").write_bytes(b"not an exr")
    with pytest.raises(dataset.DatasetError, match=r"views\[1\]\.image: cannot read view_001"):
        dataset.read(root)


def test_cli_fit_refuses_a_malformed_dataset_before_fitting(synthetic, tmp_path, capsys):
    root = _copy(synthetic, tmp_path)
    _edit(root, _set(["views", 0, "view"], "identity"))
    assert cli.main(["fit", str(root)]) == 2
    err = capsys.readouterr().err
    assert "fresnelfit: error:" in err and r"views[0].view: expected a 4x4" in err
    assert not (root / "fit").exists()
    assert cli.main(["fit", str(root), "--free", "ior,colour"]) == 2
    assert "unknown parameter(s) ['colour']" in capsys.readouterr().err


def test_cli_fits_a_noise_free_dataset_to_the_truth(synthetic, tmp_path):
    out = tmp_path / "report"
    proc = subprocess.run(
        [
            _console_script("fresnelfit"),
            "fit",
            str(synthetic),
            "--guess",
            "ior=1.3,exponent=25,kd=0.5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| ior | 1.6 |" in proc.stdout and "report written to" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["converged"] and report["free"] == ["ior", "exponent", "kd"]
    p = report["params"]
    # The noise-free bounds (IOR 1e-4, exponent 1e-3 relative, kd 1e-4 absolute).
    assert abs(p["ior"]["value"] / 1.6 - 1) < 1e-4
    assert abs(p["exponent"]["value"] / 40 - 1) < 1e-3
    assert abs(p["kd"]["value"] - 0.35) < 1e-4
    assert p["ior"]["truth"] == pytest.approx(1.6) and "error" in p["kd"]
    assert report["derived"]["r0"] == pytest.approx(((1.6 - 1) / 2.6) ** 2, rel=1e-3)
    assert len(report["loss_history"]) == report["iterations"] + 1
    for name in ("residual", "observed", "fitted"):
        for i in range(2):
            assert (out / f"{name}_{i:03d}.png").stat().st_size > 100
    assert "iteration" in proc.stderr  # the progress bar
