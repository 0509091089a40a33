"""The command line: the demo a new user runs first, and the study command."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from fresnelfit import cli, envmap, study
from fresnelfit import io as ffio


def test_demo_console_script_writes_results(tmp_path):
    exe = shutil.which("fresnelfit")
    assert exe is not None, "the fresnelfit console script is not installed"
    out = tmp_path / "demo"
    proc = subprocess.run(
        [exe, "demo", "--out", str(out)], capture_output=True, text=True, timeout=600, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert f"results written to {out.resolve()}" in proc.stdout
    names = sorted(p.name for p in out.iterdir() if p.is_file())
    assert names == sorted(
        f"{s}_accuracy.{ext}"
        for s in ("fresnel", "conductor")
        for ext in ("md", "csv", "json", "png")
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
    # The demo's table is the study's table.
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
        ("eta=0.2 k=3", "schlick"),
        ("eta=0.2 k=3", "f82_tint"),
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
