"""``python -m data_synth make``: procedural environments, deterministic collections that resume,
and samples that ``fresnelfit fit`` fits back to their truth (with the JAX and the GL renderer).
"""

from __future__ import annotations

import gc
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from data_synth import environments
from data_synth.__main__ import main as data_synth_main
from data_synth.make import make
from fresnelfit import cli
from fresnelfit.io import dataset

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


# --- issue 22: resumes with other settings, bad numbers, killed and concurrent runs -----------

TINY = [*SMALL, "--environments", "sky"]
REPO = Path(__file__).resolve().parents[1]


def _tree(root):
    """Every path under ``root`` (folders too, so an empty temporary folder counts) and the
    bytes of every file."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")), _files(root)


def _temporaries(root):
    """The hidden folders directly in ``root``: where a run keeps what it has not finished."""
    return sorted(p.name for p in root.iterdir() if p.name.startswith(".") and p.is_dir())


def test_a_killed_run_resumes_whole_and_a_concurrent_run_is_refused(tmp_path, capsys):
    out, ref, log = tmp_path / "killed", tmp_path / "whole", tmp_path / "run.log"
    args = ["make", "--n", "4", "--seed", "9", *TINY]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "data_synth", *args, "--out", str(out)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("wb"),
    )
    try:
        # Wait (bounded) until the run has finished a sample and is writing the next one.
        deadline = time.monotonic() + 300
        while not ((out / "sample_00000" / "scene.json").is_file() and _temporaries(out)):
            assert proc.poll() is None, f"the run ended before its interruption: {log.read_text()}"
            assert time.monotonic() < deadline, f"no sample in 300 s: {log.read_text()}"
            time.sleep(0.02)
        # A second run on the same folder while the first is alive: refused, and it leaves the
        # live run's temporaries alone.
        live = _temporaries(out)
        assert data_synth_main([*args, "--out", str(out)]) == 2
        assert "another `python -m data_synth make` is writing" in capsys.readouterr().err
        assert proc.poll() is None and set(live) <= set(_temporaries(out))
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert _temporaries(out), "the killed run left no temporary: nothing tested"
    killed = _tree(out)
    # A resume of the killed run (no manifest yet) with another seed is refused, untouched.
    other = tmp_path / "other"
    shutil.copytree(out, other, symlinks=True)
    assert data_synth_main(["make", "--n", "4", "--seed", "10", *TINY, "--out", str(other)]) == 2
    assert "seed 9 (the collection's" in capsys.readouterr().err
    assert _tree(other) == killed
    # The resume removes the killed run's temporaries and ends as an uninterrupted run does.
    assert data_synth_main([*args, "--out", str(out)]) == 0
    assert data_synth_main([*args, "--out", str(ref)]) == 0
    assert _temporaries(out) == []
    assert _tree(out) == _tree(ref)


def test_a_resume_with_other_settings_is_refused_and_n_may_only_grow(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["make", "--out", str(out), "--seed", "3", *TINY]
    assert data_synth_main([*args, "--n", "2"]) == 0
    before = _tree(out)
    changes = [
        (["--seed", "4"], "seed 3 (the collection's, in manifest.json) vs 4 (this run's)"),
        (["--noise", "0.5"], "noise 0.0 (the collection's, in manifest.json) vs 0.5"),
        (["--renderer", "gl"], "renderer 'jax' (the collection's, in manifest.json) vs 'gl'"),
        (["--resolution", "25"], "resolution 24 (the collection's, in manifest.json) vs 25"),
        (["--views", "2"], "views 1 (the collection's, in manifest.json) vs 2"),
        (["--cube", "9"], "cube 8 (the collection's, in manifest.json) vs 9"),
        (["--environments", "studio"], "environments ['sky'] (the collection's, in manifest"),
        (["--objects", "torus,sphere"], "objects ['sphere'] (the collection's, in manifest"),
    ]
    for change, named in changes:
        capsys.readouterr()
        assert data_synth_main([*args, "--n", "2", *change]) == 2, change
        err = capsys.readouterr().err
        assert err.startswith("data_synth: error: cannot resume") and named in err, err
        assert _tree(out) == before, change
    # Several at once are all named.
    assert data_synth_main([*args, "--n", "2", "--seed", "4", "--cube", "9"]) == 2
    err = capsys.readouterr().err
    assert "seed 3" in err and "cube 8" in err
    # A larger n extends the collection and keeps its samples.
    old = json.loads((out / "manifest.json").read_text())
    assert data_synth_main([*args, "--n", "3"]) == 0
    new = json.loads((out / "manifest.json").read_text())
    assert new["n"] == 3 and new["samples"][:2] == old["samples"]
    after = _files(out)
    assert all(after[k] == v for k, v in before[1].items() if k.startswith("sample_"))
    # A smaller n than the samples there is refused, and nothing changes.
    capsys.readouterr()
    assert data_synth_main([*args, "--n", "2"]) == 2
    assert "n is 2 but the collection" in capsys.readouterr().err
    assert _files(out) == after


BAD_NUMBERS = [
    ("noise", "inf"),
    ("noise", "nan"),
    ("noise", "-0.5"),
    ("noise", "1e39"),  # finite, but its pixels overflow float32
    ("n", "0"),
    ("n", "100001"),
    ("seed", "-1"),
    ("seed", str(2**32)),  # PRNGKey would silently give seed 0's samples
    ("seed", str(2**70)),
    ("resolution", "7"),
    ("resolution", "4097"),
    ("views", "0"),
    ("views", "1001"),
    ("cube", "0"),
    ("cube", "513"),
]


@pytest.mark.parametrize(("option", "text"), BAD_NUMBERS)
def test_numbers_out_of_range_are_refused_naming_the_option(option, text, tmp_path, capsys):
    out = tmp_path / "never"
    argv = ["make", "--out", str(out), "--n", "1", *TINY, f"--{option}", text]
    assert data_synth_main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"data_synth: error: --{option} must be "), err
    assert not out.exists()  # refused before anything is written
    value = float(text) if option == "noise" else int(text)
    kwargs = {"n": 1, option: value} if option != "n" else {"n": value}
    with pytest.raises(ValueError, match=f"^{option} must be "):
        make(out, progress=False, **kwargs)
    assert not out.exists()


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    out = tmp_path_factory.mktemp("collection") / "c"
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *TINY]) == 0
    return out


def _truth_edited(m):
    m["samples"][0]["truth"]["fresnel"]["ior"] += 0.25
    return m


DAMAGE = {
    "not JSON": (lambda m: "{not json", "it is not JSON"),
    "not an object": (lambda m: [m], "the file must be a JSON object"),
    "seed a string": (lambda m: {**m, "seed": "0"}, "field 'seed' must be an integer"),
    "noise NaN": (lambda m: {**m, "noise": math.nan}, "field 'noise' must be a finite number"),
    "no views": (
        lambda m: {k: v for k, v in m.items() if k != "views"},
        "field 'views' is missing",
    ),
    "other format": (lambda m: {**m, "format": "x"}, "(format, version) must be"),
    "n not samples": (lambda m: {**m, "n": 2}, "field 'samples' must be a list of n = 2"),
    "entry a list": (lambda m: {**m, "samples": [[]]}, "samples[0] must be a JSON object"),
    "other truth": (_truth_edited, "records other truth than these settings draw"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_manifest_is_a_clear_error_and_is_not_rewritten(
    damage, collection, tmp_path, capsys
):
    out = tmp_path / "c"
    shutil.copytree(collection, out)
    edit, message = DAMAGE[damage]
    damaged = edit(json.loads((out / "manifest.json").read_text()))
    text = damaged if isinstance(damaged, str) else json.dumps(damaged)
    (out / "manifest.json").write_text(text)
    before = _tree(out)
    capsys.readouterr()
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *TINY]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"data_synth: error: {out / 'manifest.json'} ") and message in err, err
    assert _tree(out) == before


def test_a_run_that_wrote_no_sample_does_not_bind_the_next(tmp_path, capsys, monkeypatch):
    # The first run fails before its first sample (a memory limit it cannot meet): its record
    # of settings holds nothing to continue, so another run may choose other settings.
    out = tmp_path / "c"
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", str(2**20))
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *TINY]) == 2
    assert not list(out.glob("sample_*"))
    monkeypatch.delenv("FRESNELFIT_MEMORY_LIMIT")
    other = [*TINY[: TINY.index("--resolution") + 1], "16", *TINY[TINY.index("--resolution") + 2 :]]
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *other]) == 0, (
        capsys.readouterr()
    )
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["resolution"] == 16


def test_an_output_that_is_a_dangling_link_is_named(tmp_path, capsys):
    out = tmp_path / "link"
    out.symlink_to(tmp_path / "missing")
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *TINY]) == 2
    err = capsys.readouterr().err
    assert "is a symbolic link to" in err and "which does not exist" in err


# --- audit 2: kept samples checked against the draw (NS01, NS18), Ctrl-C (NS09) --------------


def test_a_resume_without_the_manifest_checks_every_kept_sample(collection, tmp_path, capsys):
    # NS01: the manifest is deleted (after "restore it"), so only the samples say what was drawn.
    out = tmp_path / "c"
    shutil.copytree(collection, out)
    (out / "manifest.json").unlink()
    before = _tree(out)
    argv = ["make", "--out", str(out), "--n", "2", *TINY]
    capsys.readouterr()
    # Another seed draws another truth (and object) for sample 0: refused, named, untouched.
    assert data_synth_main([*argv, "--seed", "1"]) == 2
    err = capsys.readouterr().err
    assert "sample_00000 is not the sample these settings draw" in err, err
    assert "truth.fresnel.ior" in err and "in sample_00000/scene.json" in err, err
    assert "seed 0 (the sample's, in sample_00000/data_synth.json) vs 1" in err, err
    assert _tree(out) == before
    # Another resolution draws the same truth: the sample's record of its settings names it.
    assert data_synth_main([*argv, "--resolution", "25"]) == 2
    err = capsys.readouterr().err
    assert "resolution 24 (the sample's, in sample_00000/data_synth.json) vs 25" in err, err
    assert "truth." not in err and "mesh" not in err, err
    assert _tree(out) == before
    # A sample by a data_synth older than the record: its scene.json alone still refuses.
    legacy = tmp_path / "legacy"
    shutil.copytree(out, legacy)
    (legacy / "sample_00000" / "data_synth.json").unlink()
    assert data_synth_main([*argv[:2], str(legacy), *argv[3:], "--seed", "1"]) == 2
    assert "truth.fresnel.ior" in capsys.readouterr().err
    # A deleted sample is rebuilt byte for byte, and the manifest written again, as before.
    shutil.rmtree(out / "sample_00000")
    assert data_synth_main(["make", "--out", str(out), "--n", "1", *TINY]) == 0
    assert _tree(out) == _tree(collection)


def test_a_sample_folder_that_is_a_link_or_holds_one_is_refused(collection, tmp_path, capsys):
    # NS18: a link to another collection's sample (here: to a copy of the same one, which the
    # truth check alone would accept) is no sample of this collection.
    out, elsewhere = tmp_path / "c", tmp_path / "elsewhere"
    shutil.copytree(collection, out)
    shutil.copytree(out / "sample_00000", elsewhere)
    shutil.rmtree(out / "sample_00000")
    (out / "sample_00000").symlink_to(elsewhere, target_is_directory=True)
    before = _tree(out)
    argv = ["make", "--out", str(out), "--n", "2", *TINY]
    capsys.readouterr()
    assert data_synth_main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out / 'sample_00000'} is a symbolic link (to {elsewhere})" in err, err
    assert _tree(out) == before and not (out / "sample_00001").exists()
    # A real folder whose file is a link to another sample's is refused the same way.
    (out / "sample_00000").unlink()
    shutil.copytree(elsewhere, out / "sample_00000")
    (out / "sample_00000" / "view_000.exr").unlink()
    (out / "sample_00000" / "view_000.exr").symlink_to(elsewhere / "view_000.exr")
    assert data_synth_main(argv) == 2
    err = capsys.readouterr().err
    assert f"{out / 'sample_00000'} holds symbolic links (view_000.exr)" in err, err
    assert not (out / "sample_00001").exists()


@pytest.fixture
def sigint():
    """Python's own SIGINT handler for the test: a process started where SIGINT is ignored (a
    background job) would ignore it, and so would the runs it starts."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_ctrl_c_prints_one_line_exits_130_and_keeps_the_samples(tmp_path, sigint):
    # NS09: SIGINT once the first sample is written (so after the imports: an interrupt while
    # `import data_synth` loads JAX is Python's own).
    out, log = tmp_path / "c", tmp_path / "run.log"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "data_synth", "make", "--n", "6", *TINY, "--out", str(out)],
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("wb"),
    )
    try:
        deadline = time.monotonic() + 300
        while not (out / "sample_00000" / "scene.json").is_file():
            assert proc.poll() is None, f"the run ended first: {log.read_text()}"
            assert time.monotonic() < deadline, f"no sample in 300 s: {log.read_text()}"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    text = log.read_text()
    assert code == 130, text
    assert "Traceback" not in text and "Exception ignored" not in text, text
    kept = sorted(p.name for p in out.glob("sample_*"))
    last = text.replace("\r", "\n").strip().splitlines()[-1]
    assert last == (
        f"data_synth: interrupted; the {len(kept)} samples written are kept (run again to resume)"
    ), text
    assert 1 <= len(kept) < 6 and not (out / "manifest.json").exists()
    assert _temporaries(out) == []


def test_a_ctrl_c_that_lands_in_a_gc_callback_still_stops_the_run(tmp_path, capsys, sigint):
    # Python ignores (and prints) a KeyboardInterrupt raised in a gc callback, where JAX keeps
    # one; the run must stop all the same, before its next sample, and print nothing.
    out, sent = tmp_path / "c", []

    def interrupt(phase, info):
        if not sent and (out / "sample_00000" / "scene.json").is_file():
            sent.append(phase)
            signal.raise_signal(signal.SIGINT)  # its handler runs here, in the callback

    gc.callbacks.append(interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            make(
                out,
                3,
                resolution=24,
                cube=8,
                objects=("sphere",),
                environments_=("sky",),
                progress=False,
            )
    finally:
        gc.callbacks.remove(interrupt)
    assert sent, "the gc callback never ran after the first sample: nothing tested"
    assert "Exception ignored" not in capsys.readouterr().err
    assert not (out / "manifest.json").exists() and _temporaries(out) == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
