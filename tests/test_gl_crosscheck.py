"""``fresnelfit crosscheck``: every JAX result with a GL counterpart against it, on every CI run.

The full comparison runs once, through the installed console script (what a user types), and
every row of its table must pass; the report's own logic (statistics, failure files, the exit
status of a failure) is tested on constructed inputs, without GL.
"""

from __future__ import annotations

import math
import re
import subprocess

import numpy as np
import pytest
from test_cli import _console_script

from fresnelfit.gl import crosscheck

ROW = re.compile(r"^\| (?P<quantity>[^|]+) \| .* \| (?P<result>pass|FAIL) \|$")


@pytest.fixture(scope="module")
def crosscheck_run(ctx, tmp_path_factory):
    """``fresnelfit crosscheck --out DIR``; the ``ctx`` fixture skips it (or fails it under
    FRESNELFIT_REQUIRE_GL=1) when no EGL context can be made."""
    out = tmp_path_factory.mktemp("crosscheck") / "failures"
    proc = subprocess.run(
        [_console_script("fresnelfit"), "crosscheck", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        check=False,
    )
    return proc, out


def test_every_gl_comparison_passes(crosscheck_run):
    proc, out = crosscheck_run
    rows = [m for line in proc.stdout.splitlines() if (m := ROW.match(line))]
    failed = [m["quantity"] for m in rows if m["result"] != "pass"]
    assert proc.returncode == 0 and not failed, (failed, proc.stdout[-3000:], proc.stderr[-3000:])
    # Each group is there: a silently dropped group would pass vacuously.
    names = " ".join(m["quantity"] for m in rows)
    for needle in (
        "Fresnel exact [fragment]",
        "Fresnel conductor [transform_feedback]",
        "latlong lookups (linear)",
        "hemisphere lookups (nearest)",
        "dual_paraboloid lookups (linear)",
        "cube trilinear",
        "sphere coverage",
        "torus depth",
        "Coated exact glossy",
        "Coated Schlick",
        "Coated conductor",
        "Plastic exact mirror",
        "room cube face -Z [fbo]",
        "room cube face +X [copy]",
        "FBO vs copy-to-texture",
        "mip chain",
        "dual paraboloid back",
        "dynamic reflection",
    ):
        assert needle in names, needle
    assert re.search(r"^(\d+) of \1 checks passed$", proc.stdout, re.MULTILINE)
    assert proc.stdout.startswith("GL: ")
    assert not out.exists()  # nothing written when every check passes


def test_a_failed_check_writes_its_images_and_arrays(tmp_path):
    col = crosscheck._Collector()
    ref = np.linspace(0, 1, 8 * 8 * 3).reshape(8, 8, 3)
    col.add("matching", "p", "j", ref, ref, "max |d|", 0.0)
    col.add("shifted image", "p", "j", ref + 0.5, ref, "max |d|", 1e-3)
    col.add("one outlier", "p", "j", np.where(ref > 0.99, 2.0, ref), ref, "share |d| > 1e-3", 0.5)
    report = crosscheck.Report(col.checks, {"renderer": "test", "version": "0"})
    assert [c.passed for c in report.checks] == [True, False, True]
    assert report.checks[0].psnr == math.inf
    assert report.checks[1].max_abs_error == pytest.approx(0.5)
    assert report.checks[1].psnr == pytest.approx(20 * math.log10(1 / 0.5))
    assert report.checks[2].value == pytest.approx(1 / 64)
    assert not report.passed and [c.quantity for c in report.failures] == ["shifted image"]
    table = report.to_markdown()
    assert "| shifted image |" in table and "FAIL" in table and "2 of 3 checks passed" in table
    written = crosscheck._write_failures(col, tmp_path / "out")
    names = sorted(p.name for p in written)
    assert names == [
        "shifted_image.npz",
        "shifted_image_diff.png",
        "shifted_image_gl.png",
        "shifted_image_jax.png",
    ]
    saved = np.load(tmp_path / "out" / "shifted_image.npz")
    np.testing.assert_array_equal(saved["jax"], ref)


def test_cli_refuses_an_out_that_is_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("keep")
    proc = subprocess.run(
        [_console_script("fresnelfit"), "crosscheck", "--out", str(target)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "is not a folder" in proc.stderr
    assert target.read_text() == "keep"
