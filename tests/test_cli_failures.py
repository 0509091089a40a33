"""The command line on bad input and failures: multi-file outputs all or nothing, one-line
errors and no tracebacks (also for out-of-memory and XLA errors), requests too large refused
before any work, and no file a user would not expect to lose is lost."""

from __future__ import annotations

import io
import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fresnelfit import _files, cli, envmap
from fresnelfit import io as ffio


def _listing(folder: Path) -> list[str]:
    """Every entry below ``folder`` (temporaries included: their names start with a dot)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> Path:
    """An 8 x 16 lat-long probe: its chain ends in a 1 x 2 level."""
    path = tmp_path_factory.mktemp("probe") / "probe.exr"
    rng = np.random.default_rng(11)
    ffio.write_envmap(path, envmap.LatLong((rng.random((8, 16, 3)) + 0.1).astype(np.float32)))
    return path


def _error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("fresnelfit:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err, err
    return lines[0]


# ---- multi-file outputs: all or nothing --------------------------------------------------------


@pytest.mark.parametrize("suffix", [".hdr", ".exr"])
def test_chain_writes_every_level_down_to_1x2_and_the_index(probe, tmp_path, suffix, capsys):
    out = tmp_path / f"out{suffix}"
    assert cli.main(["prefilter", str(probe), str(out), "--chain", "--gloss-scale", "4"]) == 0
    index = json.loads((tmp_path / "out.json").read_text())
    assert len(index["levels"]) == 4  # 8 x 16, 4 x 8, 2 x 4, 1 x 2
    for level, entry in enumerate(index["levels"]):
        m = ffio.read_envmap(entry["files"][0])
        assert m.resolution == (8 >> level, 16 >> level)
    assert _listing(tmp_path) == sorted(["out.json", *(f"out_level{k}{suffix}" for k in range(4))])
    assert "wrote" in capsys.readouterr().out


def _fail_on(monkeypatch, name: str, *, call: int | None = None, target: str | None = None):
    """Make ``fresnelfit.io.maps._write_any`` raise on its ``call``-th call, or for ``target``."""
    real = ffio.maps._write_any
    calls: list[str] = []

    def failing(tmp, final, *args, **kwargs):
        calls.append(Path(final).name)
        if len(calls) == call or Path(final).name == target:
            raise OSError(f"No space left on device ({name})")
        return real(tmp, final, *args, **kwargs)

    monkeypatch.setattr(ffio.maps, "_write_any", failing)
    return calls


def test_chain_failing_on_its_last_level_writes_nothing(probe, tmp_path, monkeypatch, capsys):
    (tmp_path / "out_level1.hdr").write_text("an old level 1")  # must survive
    calls = _fail_on(monkeypatch, "last level", target="out_level3.hdr")
    argv = ["prefilter", str(probe), str(tmp_path / "out.hdr"), "--chain", "--gloss-scale", "4"]
    assert cli.main(argv) == 2
    assert calls == [f"out_level{k}.hdr" for k in range(4)]  # levels 0-2 were written first
    assert "No space left on device (last level)" in _error(capsys)
    assert _listing(tmp_path) == ["out_level1.hdr"]
    assert (tmp_path / "out_level1.hdr").read_text() == "an old level 1"


def test_chain_failing_on_its_index_writes_nothing(probe, tmp_path, monkeypatch, capsys):
    def failing(path, text):
        raise OSError("index failed")

    monkeypatch.setattr(_files, "write_text_atomic", failing)
    argv = ["prefilter", str(probe), str(tmp_path / "c_{level}.exr"), "--chain"]
    assert cli.main(argv) == 2
    assert "index failed" in _error(capsys)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("to", "layout", "name", "files", "fail_on"),
    [
        ("cube", "cube_faces", "c_{face}.exr", 6, 6),
        ("dual_paraboloid", "dual_paraboloid", "d_{half}.hdr", 2, 2),
    ],
)
def test_multi_file_layouts_failing_on_the_last_file_write_nothing(
    probe, tmp_path, monkeypatch, capsys, to, layout, name, files, fail_on
):
    calls = _fail_on(monkeypatch, "last file", call=fail_on)
    argv = ["convert", str(probe), str(tmp_path / name), "--to", to, "--resolution", "4"]
    assert cli.main([*argv, "--layout", layout]) == 2
    assert len(calls) == files
    assert "last file" in _error(capsys)
    assert _listing(tmp_path) == []
    monkeypatch.undo()
    assert cli.main([*argv, "--layout", layout]) == 0
    assert len(_listing(tmp_path)) == files


def test_study_table_and_plot_are_written_together(tmp_path, monkeypatch, capsys):
    from fresnelfit import studies as study

    def failing(result, path):
        raise RuntimeError("plot failed")

    monkeypatch.setattr(study, "plot", failing)
    argv = ["study", "fresnel", "--samples", "101", "-o", str(tmp_path / "t.md")]
    assert cli.main([*argv, "--plot", str(tmp_path / "p.png")]) == 1
    assert "RuntimeError: plot failed" in _error(capsys)
    assert _listing(tmp_path) == []
    monkeypatch.undo()
    assert cli.main([*argv, "--plot", str(tmp_path / "t.md")]) == 2  # one file, twice
    assert "written twice" in _error(capsys)
    assert _listing(tmp_path) == []


def test_demo_failing_half_way_leaves_nothing(tmp_path, monkeypatch, capsys):
    def failing(path=None):
        raise MemoryError("Unable to allocate 35.5 PiB")

    monkeypatch.setattr(cli.demo, "_demo_probe", failing)  # after the tables and plots are made
    out = tmp_path / "new" / "demo"
    assert cli.main(["demo", "--out", str(out), "--samples", "101"]) == 1
    assert "out of memory: Unable to allocate 35.5 PiB" in _error(capsys)
    assert _listing(tmp_path) == []  # the folders it made are gone too
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "fresnel_accuracy.md").write_text("old table")
    assert cli.main(["demo", "--out", str(tmp_path / "keep"), "--samples", "101"]) == 1
    _error(capsys)
    assert _listing(tmp_path) == ["keep", "keep/fresnel_accuracy.md"]
    assert (tmp_path / "keep" / "fresnel_accuracy.md").read_text() == "old table"


# ---- files a user would not expect to lose ---------------------------------------------------


def _copy_probe(probe: Path, folder: Path) -> Path:
    path = folder / "in.exr"
    path.write_bytes(probe.read_bytes())
    return path


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link", "other spelling"])
def test_output_equal_to_the_input_is_refused_without_force(probe, tmp_path, capsys, how):
    src = _copy_probe(probe, tmp_path)
    before = src.read_bytes()
    out = {
        "same path": src,
        "symlink": tmp_path / "link.exr",
        "hard link": tmp_path / "hard.exr",
        "other spelling": tmp_path / "sub" / ".." / "in.exr",
    }[how]
    (tmp_path / "sub").mkdir()
    if how == "symlink":
        out.symlink_to(src)
    elif how == "hard link":
        os.link(src, out)
    entries = _listing(tmp_path)
    for argv in (
        ["convert", str(src), str(out), "--to", "sphere", "--resolution", "4"],
        ["prefilter", str(src), str(out), "--exponent", "4"],
    ):
        assert cli.main(argv) == 2
        assert "would overwrite the input" in _error(capsys)
        assert src.read_bytes() == before and _listing(tmp_path) == entries
    assert (
        cli.main(["convert", str(src), str(out), "--to", "cube", "--resolution", "4", "--force"])
        == 0
    )
    assert isinstance(ffio.read_envmap(src if how != "hard link" else out), envmap.CubeMap)
    if how == "symlink":
        assert out.is_symlink()  # written through the link: the link stays


def test_chain_level_equal_to_an_input_face_is_refused(probe, tmp_path, capsys):
    cube = envmap.resample(ffio.read_envmap(probe), "cube", 4)
    ffio.write_envmap(tmp_path / "c0_{face}.exr", cube)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    # Level 0 of the chain, six faces, would be the input's own six files.
    src, out = tmp_path / "c0_{face}.exr", tmp_path / "c{level}_{face}.exr"
    assert cli.main(["prefilter", str(src), str(out), "--chain", "--gloss-scale", "4"]) == 2
    assert "would overwrite the input" in _error(capsys)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_symlinked_output_is_written_through_and_keeps_its_mode(probe, tmp_path, capsys):
    (tmp_path / "store").mkdir()
    target = tmp_path / "store" / "out.hdr"
    target.write_text("old")
    target.chmod(0o640)
    link = tmp_path / "out.hdr"
    link.symlink_to(target)
    assert cli.main(["convert", str(probe), str(link), "--resolution", "4"]) == 0
    assert link.is_symlink() and ffio.read_envmap(link).resolution == (4, 8)
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert _listing(tmp_path) == ["out.hdr", "store", "store/out.hdr"]


def test_read_only_output_is_not_replaced(probe, tmp_path, capsys):
    out = tmp_path / "out.exr"
    out.write_text("precious")
    out.chmod(0o444)
    for force in ([], ["--force"]):
        assert cli.main(["convert", str(probe), str(out), *force]) == 2
        assert "the file is read-only (mode 0444)" in _error(capsys)
    assert out.read_text() == "precious" and stat.S_IMODE(out.stat().st_mode) == 0o444
    assert _listing(tmp_path) == ["out.exr"]


# ---- requests too large, and flags that do not apply ------------------------------------------


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["convert", "{in}", "{out}", "--to", "cube", "--resolution", "1000000"], "lower --resol"),
        (["convert", "{in}", "{out}", "--supersample", "100000", "--to", "sphere"], "supersample"),
        (
            ["prefilter", "{in}", "{out}", "--exponent", "8", "--resolution", "100000"],
            "lower --res",
        ),
        (["prefilter", "{in}", "{out}", "--chain", "--resolution", "100000"], "chain of 8 levels"),
        (["prefilter", "{in}", "{out}", "--chain", "--gloss-bias", "1e9"], "must lie in"),
        (["prefilter", "{in}", "{out}", "--chain", "--gloss-scale", "0"], "must be > 0"),
        (["prefilter", "{in}", "{out}", "--chain", "--gloss-bias", "-200"], "must lie in"),
        (["prefilter", "{in}", "{out}", "--exponent", "8", "--levels", "3"], "only apply to"),
        (["prefilter", "{in}", "{out}", "--exponent", "8", "--bands", "3"], "--bands only"),
        (["prefilter", "{in}", "{out}", "--blinn-phong", "8", "--view", "0", "0", "0"], "non-zero"),
        (["convert", "{in}", "{out}", "--exposure", "2"], "--exposure applies to .png"),
        (["convert", "{in}", "{png}", "--layout", "latlong"], "does not apply to the .png"),
        (["study", "fresnel", "--samples", "1000000000000"], "lower --samples"),
    ],
)
def test_bad_requests_are_refused_before_any_work(probe, tmp_path, capsys, argv, match):
    argv = [
        a.format(**{"in": probe, "out": tmp_path / "o.exr", "png": tmp_path / "o.png"})
        if "{" in a
        else a
        for a in argv
    ]
    assert cli.main(argv) == 2
    line = _error(capsys)
    assert line.startswith("fresnelfit: error:") and match in line, line
    assert _listing(tmp_path) == []


def test_the_command_line_takes_the_librarys_limits(probe, tmp_path, capsys):
    """--bands and --exponent are refused where the library would refuse them (its own
    MAX_BANDS and MAX_EXPONENT), as argument errors, before any work."""
    for flag, value, want in (
        ("--bands", "33", "expected an integer from 0 to 32"),
        ("--exponent", "2e4", "expected an exponent in (0, 10000]"),
    ):
        extra = ["--irradiance"] if flag == "--bands" else []
        with pytest.raises(SystemExit) as exc:
            cli.main(["prefilter", str(probe), str(tmp_path / "o.exr"), *extra, flag, value])
        assert exc.value.code == 2
        assert want in capsys.readouterr().err
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("value", ["inf", "nan", "1e39"])
def test_non_finite_and_overflowing_numbers_are_argument_errors(probe, tmp_path, value, capsys):
    for argv in (
        ["prefilter", str(probe), str(tmp_path / "o.exr"), "--exponent", value],
        ["convert", str(probe), str(tmp_path / "o.png"), "--exposure", value],
    ):
        if value == "1e39" and "--exposure" in argv:
            continue  # a finite exposure; it only clips the preview
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2
    assert "expected" in capsys.readouterr().err
    assert _listing(tmp_path) == []


def test_huge_hdr_header_is_one_line_error(tmp_path, capsys):
    path = tmp_path / "huge.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 99999999 +X 99999999\nabcd")
    assert cli.main(["convert", str(path), str(tmp_path / "o.exr")]) == 2
    line = _error(capsys)
    assert "huge.hdr: truncated or corrupt Radiance HDR file" in line
    assert _listing(tmp_path) == ["huge.hdr"]


# ---- any failure: one line, a non-zero status, the traceback on request -----------------------


class XlaRuntimeError(RuntimeError):
    """Stands in for jaxlib's XlaRuntimeError (a RuntimeError with a multi-line message)."""


@pytest.mark.parametrize(
    ("exc", "status", "want"),
    [
        (MemoryError("Unable to allocate 35.5 PiB for an array"), 1, "out of memory: Unable"),
        (OverflowError("(34, 'Numerical result out of range')"), 1, "OverflowError: (34,"),
        (
            XlaRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 8 GiB\n\nbuffers: ..."),
            1,
            "XlaRuntimeError: RESOURCE_EXHAUSTED: Out of memory allocating 8 GiB",
        ),
        (KeyError("levels"), 1, "KeyError: 'levels'"),
        (PermissionError(13, "Permission denied"), 2, "Permission denied"),
        (ValueError("a bad\nvalue"), 2, "a bad value"),
    ],
)
def test_any_failure_is_one_line_and_a_non_zero_status(
    probe, tmp_path, monkeypatch, capsys, exc, status, want
):
    def failing(*args, **kwargs):
        raise exc

    monkeypatch.setattr(envmap, "resample", failing)
    argv = ["convert", str(probe), str(tmp_path / "o.exr"), "--to", "cube"]
    assert cli.main(argv) == status
    line = _error(capsys)
    assert line.startswith("fresnelfit: error: ") and want in line, line
    if status == 1:
        assert "FRESNELFIT_DEBUG=1" in line
    assert _listing(tmp_path) == []
    # With --debug (before or after the command) or FRESNELFIT_DEBUG=1 the error propagates.
    for debug_argv in (["--debug", *argv], [*argv, "--debug"]):
        with pytest.raises(type(exc)):
            cli.main(debug_argv)
    monkeypatch.setenv("FRESNELFIT_DEBUG", "1")
    with pytest.raises(type(exc)):
        cli.main(argv)


def test_interrupt_is_one_line_and_status_130(probe, tmp_path, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(envmap, "resample", interrupted)
    assert cli.main(["convert", str(probe), str(tmp_path / "o.exr"), "--to", "cube"]) == 130
    assert "interrupted" in _error(capsys)


def test_console_script_prints_no_traceback_and_help_documents_debugging(tmp_path):
    path = tmp_path / "huge.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 99999999 +X 99999999\nabcd")
    run = [sys.executable, "-m", "fresnelfit"]
    proc = subprocess.run(
        [*run, "convert", str(path), str(tmp_path / "o.exr")],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "FRESNELFIT_DEBUG": ""},
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("fresnelfit: error: ") and proc.stderr.count("\n") == 1
    helptext = subprocess.run(
        [*run, "convert", "--help"], capture_output=True, text=True, check=True, timeout=120
    ).stdout
    assert "FRESNELFIT_DEBUG=1" in helptext and "--force" in helptext


# ---- output folders, a closed standard output, the memory limit --------------------------------


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory, probe) -> Path:
    """A 1-view 16^2 dataset without a guess (dataset.write: no rendering) under the probe."""
    from data_synth import datasets
    from fresnelfit.io import dataset

    rng = np.random.default_rng(5)
    return dataset.write(
        tmp_path_factory.mktemp("ds") / "ds",
        [rng.random((16, 16, 3)).astype(np.float32)],
        datasets.orbit_cameras(1),
        mesh={"generator": "uv_sphere", "args": {"n_lat": 4, "n_lon": 8}},
        environment=probe,
    )


def _stand_in_fit(images, mesh, cameras, env, material, *, free, **kwargs):
    """fit.fit's result without fitting: the start, converged (the files are what is tested)."""
    from fresnelfit import fit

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


def _no_work(*args, **kwargs):
    raise AssertionError("the work started before --out was checked")


@pytest.mark.parametrize("command", ["fit", "demo", "crosscheck"])
def test_out_a_dangling_link_is_refused_before_any_work(
    tiny_dataset, tmp_path, monkeypatch, capsys, command
):
    from fresnelfit import fit, studies

    monkeypatch.setattr(fit, "fit", _no_work)
    monkeypatch.setattr(studies, "fresnel_accuracy", _no_work)  # the demo's first step
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nowhere")
    argv = [command, *([str(tiny_dataset)] if command == "fit" else []), "--out", str(link)]
    assert cli.main(argv) == 2
    line = _error(capsys)
    want = f"--out {link} is a symbolic link to {tmp_path / 'nowhere'}, which does not exist"
    assert want in line, line
    assert _listing(tmp_path) == ["dangling"]


class _ClosedPipe:
    """A standard output whose reader has gone (``| head -c 20``): every write fails."""

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")


def test_a_closed_standard_output_ends_the_output_quietly(tiny_dataset, tmp_path, monkeypatch):
    from fresnelfit import fit

    monkeypatch.setattr(fit, "fit", _stand_in_fit)
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    out = tmp_path / "fit"
    assert cli.main(["fit", str(tiny_dataset), "--out", str(out)]) == 0, err.getvalue()
    assert _listing(out) == sorted(
        ["report.json", "observed_000.png", "fitted_000.png", "residual_000.png"]
    )
    plot = tmp_path / "p.png"
    assert cli.main(["study", "fresnel", "--samples", "101", "--plot", str(plot)]) == 0
    assert plot.read_bytes()[:4] == b"\x89PNG"
    assert "error" not in err.getvalue() and "Broken pipe" not in err.getvalue(), err.getvalue()


def test_the_console_script_exits_quietly_into_a_closed_pipe(tmp_path):
    # The table is flushed as the process ends: a pipe whose reader has closed it already.
    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "fresnelfit", "study", "fresnel", "--samples", "101"],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
            check=False,
        )
    finally:
        os.close(write)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


@pytest.mark.parametrize("value", ["inf", "1e400", "-5", "0", "nan", "1G"])
def test_a_memory_limit_that_is_no_positive_number_is_a_one_line_error(monkeypatch, capsys, value):
    from fresnelfit import _validate

    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", value)
    want = f"FRESNELFIT_MEMORY_LIMIT must be a positive number of bytes; got {value!r}"
    with pytest.raises(ValueError, match=re.escape(want)):
        _validate.memory_limit()
    assert cli.main(["study", "fresnel", "--samples", "101"]) == 2
    assert _error(capsys) == f"fresnelfit: error: {want}"
