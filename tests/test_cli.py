"""The command line: the demo a new user runs first, and the study command."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
import sysconfig
import warnings
from pathlib import Path

import numpy as np
import pytest

from fresnelfit import cli, envmap
from fresnelfit import io as ffio
from fresnelfit import studies as study


def _console_script(name: str) -> Path:
    """The console script ``name`` that the running interpreter's environment installed.

    It is looked up in that environment's scripts directory (``sysconfig``'s "scripts" path for
    ``sys.executable``), not on ``PATH``: the README's test command runs ``.venv/bin/python -m
    pytest`` without activating the venv, and a ``fresnelfit`` elsewhere on ``PATH`` (an older
    install) is not the one under test.
    """
    scripts = Path(sysconfig.get_path("scripts"))
    for candidate in (scripts / name, scripts / f"{name}.exe"):
        if candidate.is_file():
            return candidate
    raise AssertionError(
        f"the {name!r} console script is not installed in this interpreter's environment: "
        f"looked for {scripts / name} (sys.executable = {sys.executable}); install the package "
        "into it, e.g. `.venv/bin/pip install -e .[test]`"
    )


def test_demo_console_script_writes_results(tmp_path):
    """The main job end to end, at a reduced size (one object, 48^2): the study, the maps, a
    render fitted back with exact Fresnel and with Schlick's, and its JSON summary."""
    exe = _console_script("fresnelfit")
    out = tmp_path / "demo"
    proc = subprocess.run(
        [exe, "demo", "--out", str(out), "--object", "sphere", "--resolution", "48"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"results written to {out.resolve()}" in proc.stdout
    names = sorted(p.name for p in out.iterdir() if p.is_file())
    assert names == sorted(
        [
            *(
                f"{s}_accuracy.{ext}"
                for s in ("fresnel", "conductor")
                for ext in ("md", "csv", "json", "png")
            ),
            "fit.md",
            "summary.json",
        ]
    )
    # The bundled probe in all five parameterizations, and a cube cross that reads back.
    previews = sorted(p.name for p in (out / "envmaps").glob("*.png"))
    assert previews == sorted(
        f"courtyard_{k}.png" for k in ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere")
    )
    with warnings.catch_warnings():  # the CC0 probe's lossy DWAB pixels dip below zero
        warnings.simplefilter("ignore", ffio.NegativeRadianceWarning)
        cube = ffio.read_envmap(out / "envmaps" / "courtyard_cube_vcross.exr")
    assert cube.kind == "cube" and cube.resolution == (128, 128)
    prefiltered = sorted(p.name for p in (out / "prefilter").glob("*.png"))
    assert prefiltered == sorted(
        f"courtyard_{k}.png" for k in ("mirror", "phong256", "phong32", "phong4", "irradiance")
    )
    # The render (EXR and PNG) and each fit's residual image.
    assert sorted(p.name for p in (out / "fit").iterdir()) == sorted(
        ["sphere.exr", "sphere.png", "sphere_exact_residual.png", "sphere_schlick_residual.png"]
    )
    image, _ = ffio.read_exr(out / "fit" / "sphere.exr")
    assert image.shape == (48, 48, 3) and image.max() > 0
    # The summary: the exact model recovers the truth (the noise-free bounds), Schlick
    # is off by its bias (docs/model_bias.md: about +1.6% in the IOR at 1.6) and fits worse.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["truth"] == {"ior": 1.6, "exponent": 40.0, "kd": 0.35}
    fits = {r["model"]: r for r in summary["fits"]}
    exact, schlick = fits["exact"], fits["schlick"]
    assert exact["converged"] and schlick["converged"]
    assert abs(exact["ior_error"]) < 1e-4 and abs(exact["exponent_error"]) < 1e-3
    assert abs(exact["kd_error"]) < 1e-4
    assert 2e-3 < abs(schlick["ior_error"]) < 5e-2
    assert schlick["residual_rms_relative"] > 10 * exact["residual_rms_relative"]
    assert "| sphere | Schlick |" in proc.stdout and "| sphere | exact |" in proc.stdout
    # The demo's Fresnel table is the study's table.
    rows = list(csv.DictReader(io.StringIO((out / "fresnel_accuracy.csv").read_text())))
    want = study.fresnel_accuracy()
    assert [r["config"] for r in rows] == [r.config for r in want.rows]
    assert float(rows[2]["max_under"]) == want.rows[2].max_under


def test_study_markdown_to_stdout(capsys):
    assert cli.main(["study", "fresnel", "--ior", "1.5", "--samples", "2001"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("| configuration |")
    assert "| n=1.5 outside | schlick |" in out and "| n=1.5 inside | schlick_ior |" in out


def test_study_json_output_file_and_plot(tmp_path, capsys):
    table, plot = tmp_path / "t.json", tmp_path / "p.png"
    code = cli.main(
        [
            "study",
            "fresnel",
            "--ior",
            "1.33",
            "2.4",
            "--format",
            "json",
            "--samples",
            "1001",
            "--sides",
            "inside",
            "-o",
            str(table),
            "--plot",
            str(plot),
        ]
    )
    assert code == 0
    data = json.loads(table.read_text())
    assert [r["config"] for r in data["rows"]] == ["n=1.33 inside"] * 2 + ["n=2.4 inside"] * 2
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert capsys.readouterr().out == ""


def test_conductor_study_csv(capsys):
    assert (
        cli.main(["study", "conductor", "--nk", "0.2", "3", "--format", "csv", "--samples", "1001"])
        == 0
    )
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [(r["config"], r["model"]) for r in rows] == [
        ("n=0.2 k=3", "schlick"),
        ("n=0.2 k=3", "f82_tint"),
    ]


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["study", "fresnel", "--ior", "1.0"], "each ior must be"),
        (["study", "fresnel", "--relative-cut", "120"], "relative_cut_deg"),
        (["study", "conductor", "--nk", "0.2", "-3"], "k >= 0"),
    ],
)
def test_bad_values_exit_2_with_message(argv, match, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("fresnelfit: error:") and match in err


def test_bad_output_path_leaves_nothing(tmp_path, capsys):
    target = tmp_path / "no" / "such" / "table.md"
    assert cli.main(["study", "fresnel", "--samples", "101", "-o", str(target)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_argparse_errors_and_help():
    with pytest.raises(SystemExit) as exc:
        cli.main(["study", "fresnel", "--format", "xml"])
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        cli.main(["study", "fresnel", "--samples", "two"])
    proc = subprocess.run(
        [sys.executable, "-m", "fresnelfit", "--help"], capture_output=True, text=True, check=True
    )
    assert "demo" in proc.stdout and "study" in proc.stdout


DATA = Path(__file__).parent / "data" / "envmaps"


def test_convert_between_kinds_and_layouts(tmp_path, capsys):
    out = tmp_path / "stage_{face}.exr"
    assert (
        cli.main(
            [
                "convert",
                str(DATA / "StageEnvLatLong.exr"),
                str(out),
                "--to",
                "cube",
                "--resolution",
                "32",
                "--layout",
                "cube_faces",
            ]
        )
        == 0
    )
    assert len(list(tmp_path.glob("stage_*.exr"))) == 6
    cube = ffio.read_envmap(out)
    assert isinstance(cube, envmap.CubeMap) and cube.resolution == (32, 32)
    png = tmp_path / "preview.png"
    assert (
        cli.main(
            [
                "convert",
                str(tmp_path / "stage_{face}.exr"),
                str(png),
                "--to",
                "sphere",
                "--resolution",
                "64",
            ]
        )
        == 0
    )
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "wrote" in capsys.readouterr().out


def test_convert_reports_bad_input(tmp_path, capsys):
    assert cli.main(["convert", str(tmp_path / "missing.exr"), str(tmp_path / "o.exr")]) == 2
    assert "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["convert", "a.exr", "b.exr", "--to", "octahedral"])
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def small_probe(tmp_path_factory):
    """A 16^2 cube of the Stage probe, written as an EXR cross."""
    path = tmp_path_factory.mktemp("probe") / "stage_cube.exr"
    src = ffio.read_envmap(DATA / "StageEnvLatLong.exr")
    ffio.write_envmap(path, envmap.resample(src, "cube", 16), "cube_vcross")
    return path


def test_prefilter_exponent_irradiance_and_blinn_phong(small_probe, tmp_path, capsys):
    from fresnelfit import prefilter

    src = ffio.read_envmap(small_probe)
    out = tmp_path / "phong.exr"
    assert cli.main(["prefilter", str(small_probe), str(out), "--exponent", "20"]) == 0
    got = ffio.read_envmap(out)
    # float32 EXR round trip: the file holds exactly what the library computes.
    np.testing.assert_array_equal(got.levels[0], prefilter.phong(src, 20.0).levels[0])
    irr = tmp_path / "irr.exr"
    argv = ["prefilter", str(small_probe), str(irr), "--irradiance", "--resolution", "8"]
    assert cli.main(argv) == 0
    want = prefilter.irradiance(src, size=8).levels[0]
    np.testing.assert_array_equal(ffio.read_envmap(irr).levels[0], want)
    bp = tmp_path / "bp.exr"
    argv = ["prefilter", str(small_probe), str(bp), "--blinn-phong", "30", "--view", "0", "0", "1"]
    assert cli.main(argv) == 0
    want = prefilter.blinn_phong(src, 30.0, (0.0, 0.0, 1.0)).levels[0]
    np.testing.assert_array_equal(ffio.read_envmap(bp).levels[0], want)
    assert "wrote" in capsys.readouterr().out


def test_prefilter_chain_writes_levels_and_index(small_probe, tmp_path):
    from fresnelfit import prefilter

    out = tmp_path / "chain_{level}.exr"
    assert cli.main(["prefilter", str(small_probe), str(out), "--chain", "--gloss-scale", "6"]) == 0
    index = json.loads((tmp_path / "chain.json").read_text())
    want = prefilter.gloss_exponents(8, gloss_scale=6, gloss_bias=1, size=16)  # clamped to 5
    assert [lv["exponent"] for lv in index["levels"]] == list(want) and len(want) == 5
    src = ffio.read_envmap(small_probe)
    for level, e in enumerate(want):
        m = ffio.read_envmap(tmp_path / f"chain_{level}.exr")
        assert m.resolution == (16 >> level, 16 >> level)
        expected = prefilter.phong(src, e, size=16 >> level).levels[0]
        np.testing.assert_array_equal(m.levels[0], expected)
        assert index["levels"][level]["files"] == [str(tmp_path / f"chain_{level}.exr")]


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--irradiance", "--method", "fast"], "sh or brute"),
        (["--exponent", "8", "--method", "sh"], "for --irradiance"),
        (["--blinn-phong", "8"], "needs --view"),
        (["--exponent", "8", "--view", "0", "0", "1"], "only used with --blinn-phong"),
    ],
)
def test_prefilter_rejects_bad_combinations_and_writes_nothing(
    small_probe, tmp_path, capsys, extra, match
):
    assert cli.main(["prefilter", str(small_probe), str(tmp_path / "o.exr"), *extra]) == 2
    assert match in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(SystemExit):
        cli.main(["prefilter", str(small_probe), str(tmp_path / "o.exr"), "--exponent", "0"])


def test_the_console_script_leaves_a_late_interrupt_alone(monkeypatch, capsys):
    """Once ``fresnelfit`` has written its results, a Ctrl-C during the interpreter's shutdown
    must not break JAX's exit handlers into a traceback: the console entry ignores it."""
    import signal

    from fresnelfit import cli

    monkeypatch.setattr(sys, "argv", ["fresnelfit", "--version"])
    before = signal.getsignal(signal.SIGINT)
    try:
        assert cli.console() == 0
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
    assert capsys.readouterr().out.strip()  # the version


def test_fit_without_a_guess_starts_where_the_help_says(tmp_path, monkeypatch, capsys):
    """No dataset guess, --free ior,kd: the start is the help's ior 1.5, exponent 30, kd 0.5,
    ks 1, and what is not free stays there (a Phong lobe of exponent 30, not a mirror); the
    report and the printout say so.  fit.fit is a stand-in (the start is what is tested)."""
    from data_synth import datasets
    from fresnelfit import fit
    from fresnelfit.io import dataset

    rng = np.random.default_rng(6)
    env = tmp_path / "env.exr"
    ffio.write_envmap(env, envmap.LatLong((rng.random((8, 16, 3)) + 0.1).astype(np.float32)))
    ds = dataset.write(
        tmp_path / "ds",
        [rng.random((16, 16, 3)).astype(np.float32)],
        datasets.orbit_cameras(1),
        mesh={"generator": "uv_sphere", "args": {"n_lat": 4, "n_lon": 8}},
        environment=env,
    )
    started = []

    def stand_in(images, mesh, cameras, env, material, *, free, **kwargs):
        started.append((material, free))
        names = list(free)
        return fit.FitResult(
            params={n: 0.5 for n in names},
            stderr={n: 0.01 for n in names},
            material=material,
            labels=names,
            covariance=np.eye(len(names)),
            correlation=np.eye(len(names)),
            residuals=[np.zeros_like(np.asarray(im)) for im in images],
            loss=0.0,
            loss_history=[0.0],
            iterations=1,
            converged=True,
            result="a stand-in",
            wall_time=0.0,
        )

    monkeypatch.setattr(fit, "fit", stand_in)
    assert cli.main(["fit", str(ds), "--free", "ior,kd"]) == 0
    ((material, free),) = started
    assert free == ("ior", "kd")
    assert material.exponent is not None and float(material.exponent) == 30.0
    assert float(material.fresnel.ior) == 1.5 and float(material.kd) == 0.5
    assert float(material.ks) == 1.0
    start = json.loads((ds / "fit" / "report.json").read_text())["start"]
    assert start["exponent"] == 30.0 and start["mirror"] is False
    assert start["ior"] == 1.5 and start["kd"] == 0.5 and start["ks"] == 1.0
    assert start["fixed"] == ["exponent", "ks"] and start["from"] == "the defaults"
    out = capsys.readouterr().out
    assert (
        "start (the defaults): ior 1.5, exponent 30, kd 0.5, ks 1; kept fixed: exponent, ks" in out
    )
    helptext = subprocess.run(
        [sys.executable, "-m", "fresnelfit", "fit", "--help"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    ).stdout
    assert "ior 1.5, exponent 30, kd 0.5, ks 1" in " ".join(helptext.split())
