"""``fresnelfit crosscheck``: every JAX result with a GL counterpart against it, on every CI run.

The full comparison runs once, through the installed console script (what a user types), and
every row of its table must pass under the tolerance set of its renderer (llvmpipe's, measured
there, on CI); an error 5 times llvmpipe's must fail there.  The report's own logic
(statistics, failure files, the exit status of a failure, the choice of tolerances) is tested on
constructed inputs, without GL.
"""

from __future__ import annotations

import math
import re
import subprocess

import numpy as np
import pytest
from test_cli import _console_script

from fresnelfit import fresnel
from fresnelfit.gl import _checks, _report, crosscheck
from fresnelfit.gl.context import gl_info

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


def _is_llvmpipe(ctx) -> bool:
    return gl_info(ctx)["renderer"].startswith("llvmpipe")


def test_the_renderers_tolerance_set_is_applied_and_named(ctx, crosscheck_run):
    """On Mesa's llvmpipe (this machine, CI) the tight set measured there, on any other
    renderer the GPU set; the table's second line names it and its tolerances are that set's."""
    proc, _ = crosscheck_run
    expected = "llvmpipe" if _is_llvmpipe(ctx) else "gpu"
    assert proc.stdout.splitlines()[1].startswith(f"tolerances: {expected} ("), proc.stdout[:300]
    tol = crosscheck.TOLERANCES[expected]
    cells = {
        line.split(" | ")[0].lstrip("| "): line.split(" | ")[-2]
        for line in proc.stdout.splitlines()
        if ROW.match(line)
    }
    for quantity, key in (
        ("Fresnel exact [fragment]", "Fresnel exact"),
        ("torus depth", "depth"),
        ("sphere coverage", "coverage"),
        ("room dual paraboloid back", "room dual paraboloid"),
        ("Plastic exact mirror: shade(v, n)", "Plastic exact mirror: shade(v, n)"),
    ):
        assert cells[quantity] == f"{tol[key]:.3g}", (quantity, cells[quantity], tol[key])


def test_llvmpipe_tolerances_catch_an_error_five_times_the_measured_one(ctx, monkeypatch):
    """The JAX side of exact Fresnel shifted by 5x the error llvmpipe shows: its rows fail under
    the llvmpipe set; the GPU set (the tolerance every renderer had before) lets it pass."""
    if not _is_llvmpipe(ctx):
        pytest.skip(f"the llvmpipe tolerances are for llvmpipe, not {gl_info(ctx)['renderer']}")
    rows = ("Fresnel exact [fragment]", "Fresnel exact [transform_feedback]")

    def fresnel_rows(tolerances):
        col = _checks._Collector()
        _checks._check_fresnel(ctx, col, tolerances)
        return {c.quantity: c for c in col.checks if c.quantity in rows}

    measured = fresnel_rows(crosscheck.TOLERANCES["llvmpipe"])
    assert all(c.passed for c in measured.values()), measured
    # 5x the larger measured error, and at least 5 float32 ulps of 1 should llvmpipe agree
    # exactly one day (a shift of 0 would test nothing).
    shift = 5 * max(max(c.value for c in measured.values()), float(np.finfo(np.float32).eps))
    exact = fresnel.exact
    monkeypatch.setattr(fresnel, "exact", lambda *a, **k: exact(*a, **k) + shift)
    tight = fresnel_rows(crosscheck.TOLERANCES["llvmpipe"])
    loose = fresnel_rows(crosscheck.TOLERANCES["gpu"])
    assert [c.passed for c in tight.values()] == [False, False], tight
    assert all(tight[q].value >= 4 * measured[q].value for q in rows), tight
    assert [c.passed for c in loose.values()] == [True, True], loose


@pytest.mark.parametrize(
    ("renderer", "expected"),
    [
        ("llvmpipe (LLVM 15.0.6, 256 bits)", "llvmpipe"),
        ("llvmpipe (LLVM 19.1.7, 128 bits)", "llvmpipe"),
        ("NVIDIA GeForce RTX 4090/PCIe/SSE2", "gpu"),
        ("AMD Radeon RX 7900 XTX (radeonsi, navi31, LLVM 15.0.7, DRM 3.49, 6.1.0)", "gpu"),
        ("Mesa Intel(R) UHD Graphics 620 (KBL GT2)", "gpu"),
        ("softpipe", "gpu"),  # not measured: the loose set
        ("", "gpu"),
        (None, "gpu"),
    ],
)
def test_tolerance_set_follows_the_renderer(renderer, expected):
    info = {"renderer": renderer, "vendor": "x", "version": "4.5"}
    assert crosscheck.tolerance_set(info) == expected
    report = crosscheck.Report([], info)
    assert report.tolerances == expected
    assert report.to_markdown().splitlines()[1].startswith(f"tolerances: {expected} (")


def test_tolerance_sets_cover_the_same_checks_and_llvmpipe_is_the_tighter():
    llvmpipe, gpu = crosscheck.TOLERANCES["llvmpipe"], crosscheck.TOLERANCES["gpu"]
    assert sorted(crosscheck.TOLERANCES) == ["gpu", "llvmpipe"] and llvmpipe.keys() == gpu.keys()
    assert all(0 <= llvmpipe[k] <= gpu[k] for k in gpu), {k: (llvmpipe[k], gpu[k]) for k in gpu}
    # tight: on average more than 10x below the GPU bounds (those that are not 0)
    ratios = [gpu[k] / llvmpipe[k] for k in gpu if gpu[k] > 0]
    assert np.exp(np.mean(np.log(ratios))) > 10, ratios
    with pytest.raises(ValueError, match="tolerances must be one of"):
        crosscheck.Report([], {"renderer": "llvmpipe"}, tolerances="fast")


def test_a_failed_check_writes_its_images_and_arrays(tmp_path):
    col = _checks._Collector()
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
    written = _report.write_failures(col.failed_arrays, tmp_path / "out")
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
