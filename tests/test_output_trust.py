"""Outputs in folders other users can write: another user's symbolic link in a sticky shared
folder (``/tmp``) is not written through, another user's file in a sticky folder is refused
before any work (rename over it cannot succeed), and a link planted under a dataset while
``fresnelfit fit`` runs does not redirect its files.

The second user's link or file is made by ``chown``, so those tests need root (they run as root
in this project's checks) and are skipped otherwise.  No test fits: ``fresnelfit.fit.fit`` is
replaced by a stand-in that returns its start (what is tested is where files go).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from data_synth import datasets
from fresnelfit import cli, envmap, fit, fresnel, shading
from fresnelfit import io as ffio
from fresnelfit.io import dataset

OTHER, THIRD = 54321, 54322  # user ids of no one on the machine: "another user"
RES = 16  # view side in pixels: the files are what is tested, not the pixels

needs_root = pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() != 0,
    reason="giving a link or file to another user (chown) needs root",
)


def _listing(folder: Path) -> list[str]:
    """Every entry below ``folder`` (temporaries and backups included: dot names)."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _error(capsys) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("fresnelfit:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("probe") / "probe.exr"
    rng = np.random.default_rng(3)
    ffio.write_envmap(path, envmap.LatLong((rng.random((8, 16, 3)) + 0.1).astype(np.float32)))
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory, probe) -> Path:
    """A 1-view 16^2 dataset (dataset.write, no rendering) under an 8 x 16 lat-long map."""
    rng = np.random.default_rng(4)
    return dataset.write(
        tmp_path_factory.mktemp("ds") / "ds",
        [rng.random((RES, RES, 3)).astype(np.float32)],
        datasets.orbit_cameras(1),
        mesh={"generator": "uv_sphere", "args": {"n_lat": 4, "n_lon": 8}},
        environment=probe,
        truth=shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6)),
    )


@pytest.fixture
def root(base, tmp_path) -> Path:
    return Path(shutil.copytree(base, tmp_path / "ds"))


def _stand_in(images, mesh, cameras, env, material, *, free, then=None, **kwargs):
    """What fit.fit returns, without fitting: the start, converged; ``then()`` runs first."""
    if then is not None:
        then()
    names = list(free)
    eye = np.eye(len(names))
    return fit.FitResult(
        params={n: 0.5 for n in names},
        stderr={n: 0.01 for n in names},
        material=material,
        labels=names,
        covariance=eye,
        correlation=eye,
        residuals=[np.zeros_like(np.asarray(im)) for im in images],
        loss=0.0,
        loss_history=[0.0],
        iterations=1,
        converged=True,
        result="a stand-in",
        wall_time=0.0,
    )


def _no_fit(*args, **kwargs):
    raise AssertionError("the fit ran before its outputs were checked")


# ---- another user's link in a sticky shared folder ----------------------------------------------


def _shared(tmp_path: Path) -> Path:
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o1777)  # as /tmp: anyone may add a name, only its owner remove it
    return shared


def _victim(tmp_path: Path) -> Path:
    (tmp_path / "home").mkdir()
    victim = tmp_path / "home" / "notes.txt"
    victim.write_text("the user's notes")
    return victim


def _planted(shared: Path, name: str, to: Path, uid: int = OTHER) -> Path:
    link = shared / name
    link.symlink_to(to)
    os.lchown(link, uid, uid)
    return link


@needs_root
@pytest.mark.parametrize(
    "argv",
    [
        ["convert", "{probe}", "{link}", "--to", "cube", "--resolution", "4"],
        ["prefilter", "{probe}", "{link}", "--exponent", "4", "--resolution", "4"],
        ["study", "fresnel", "--samples", "101", "-o", "{link}"],
        ["study", "fresnel", "--samples", "101", "--plot", "{link}"],
    ],
    ids=["convert", "prefilter", "study-o", "study-plot"],
)
def test_another_users_link_in_a_sticky_shared_folder_is_not_written_through(
    probe, tmp_path, capsys, argv
):
    shared, victim = _shared(tmp_path), _victim(tmp_path)
    suffix = ".md" if "-o" in argv else ".png" if "--plot" in argv or "convert" in argv else ".hdr"
    link = _planted(shared, f"out{suffix}", victim)
    argv = [a.format(probe=probe, link=link) for a in argv]
    assert cli.main(argv) == 2
    line = _error(capsys)
    assert f"{link} is a symbolic link (to {victim}) owned by user id {OTHER}" in line, line
    assert "sticky folder anyone may write to" in line and "fs.protected_symlinks" in line
    assert victim.read_text() == "the user's notes"
    assert _listing(tmp_path) == ["home", "home/notes.txt", "shared", f"shared/out{suffix}"]


@needs_root
def test_a_link_on_the_way_or_dangling_is_refused_the_callers_own_followed(probe, tmp_path, capsys):
    shared, victim = _shared(tmp_path), _victim(tmp_path)
    _planted(shared, "dir", victim.parent)  # a folder on the way
    _planted(shared, "new.png", victim.parent / "new.png")  # would create the user's file
    for out in (shared / "dir" / "new.png", shared / "new.png"):  # each makes home/new.png
        assert cli.main(["convert", str(probe), str(out), "--to", "cube"]) == 2
        assert f"owned by user id {OTHER}" in _error(capsys)
    assert victim.read_text() == "the user's notes" and _listing(victim.parent) == ["notes.txt"]
    # The caller's own link is followed, and so is the folder owner's (the kernel's rule).
    argv = ["convert", str(probe), str(shared / "mine.png"), "--to", "cube", "--resolution", "4"]
    _planted(shared, "mine.png", victim, uid=os.geteuid())
    assert cli.main(argv) == 0
    assert victim.read_bytes()[:4] == b"\x89PNG" and (shared / "mine.png").is_symlink()
    victim.write_text("again")
    os.chown(shared, OTHER, OTHER)
    _planted(shared, "owner.png", victim, uid=OTHER)
    assert cli.main([*argv[:2], str(shared / "owner.png"), *argv[3:]]) == 0
    assert victim.read_bytes()[:4] == b"\x89PNG"


@needs_root
@pytest.mark.parametrize("command", ["fit", "demo"])
def test_an_output_folder_through_another_users_link_is_refused_before_any_work(
    root, tmp_path, capsys, monkeypatch, command
):
    from fresnelfit import studies as study

    shared = _shared(tmp_path)
    (tmp_path / "proj").mkdir()
    link = _planted(shared, "results", tmp_path / "proj")
    monkeypatch.setattr(fit, "fit", _no_fit)
    monkeypatch.setattr(study, "fresnel_accuracy", _no_fit)  # the demo's first step
    argv = [command, *([str(root)] if command == "fit" else []), "--out", str(link)]
    assert cli.main(argv) == 2
    assert f"{link} is a symbolic link (to {tmp_path / 'proj'}) owned by" in _error(capsys)
    assert _listing(tmp_path / "proj") == []


# ---- another user's file in a sticky folder -----------------------------------------------------


@needs_root
def test_fit_refuses_another_users_file_in_a_sticky_output_folder_before_fitting(
    root, tmp_path, capsys, monkeypatch
):
    shared = _shared(tmp_path)
    os.chown(shared, OTHER, OTHER)  # someone else's shared folder
    planted = shared / "report.json"
    planted.write_text('{"planted": true}')
    planted.chmod(0o666)  # writable by anyone: only the sticky bit stops a rename over it
    os.chown(planted, THIRD, THIRD)
    monkeypatch.setattr(fit, "fit", _no_fit)
    assert cli.main(["fit", str(root), "--out", str(shared)]) == 2
    line = _error(capsys)
    assert f"cannot write {planted}: the file belongs to user id {THIRD}" in line, line
    assert "sticky folder" in line and "only the file's owner or the folder's" in line
    assert _listing(shared) == ["report.json"]  # no backup, no temporary
    assert planted.read_text() == '{"planted": true}'


# ---- a link planted under the dataset while fit runs --------------------------------------------


def _plant_fit_link(root: Path, to: Path):
    """Make ``root/fit`` a link to ``to`` (removing the empty folder fit made, if it did)."""

    def plant() -> None:
        out = root / "fit"
        if out.is_dir() and not out.is_symlink():
            out.rmdir()
        out.symlink_to(to, target_is_directory=True)

    return plant


def test_fit_refuses_a_link_planted_in_the_dataset_while_it_fits(
    root, tmp_path, capsys, monkeypatch
):
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "report.json").write_text("the user's own report")
    plant = _plant_fit_link(root, proj)
    monkeypatch.setattr(fit, "fit", lambda *a, **k: _stand_in(*a, then=plant, **k))
    assert cli.main(["fit", str(root)]) == 2
    line = _error(capsys)
    assert f"{root / 'fit'} is a symbolic link inside the dataset {root}" in line, line
    assert "made after the folder was checked" in line and "nothing was written" in line
    assert _listing(proj) == ["report.json"]
    assert (proj / "report.json").read_text() == "the user's own report"
    # Without the link the same run writes its files (into the folder it made before fitting).
    (root / "fit").unlink()
    monkeypatch.setattr(fit, "fit", _stand_in)
    assert cli.main(["fit", str(root)]) == 0
    assert _listing(root / "fit") == sorted(
        ["report.json", "observed_000.png", "fitted_000.png", "residual_000.png"]
    )
