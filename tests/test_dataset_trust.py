"""An untrusted dataset cannot make fresnelfit read or write outside its folder (issue 22).

``dataset.read`` opens only regular files inside the dataset folder, every link followed: the
environment's files after ``{face}``/``{half}`` expansion, ``scene.json`` itself and every file
a mesh names included.  ``fresnelfit fit`` refuses, before fitting and writing nothing, an output
folder that is a link the dataset holds, an output file that a link leads out of the output
folder, and an output that is one of the dataset's files.  A ``scene.json`` nested too deeply
and a mask that is not 0/1 are DatasetErrors.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from data_synth import datasets
from fresnelfit import cli, envmap, fresnel, shading
from fresnelfit import io as fio
from fresnelfit import mesh as _mesh
from fresnelfit.io import dataset

TRUTH = shading.Material(0.35, 1.0, 40.0, fresnel.Dielectric(1.6))
RES = 16  # view side in pixels: the reader checks files and fields, not the pixels


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A 1-view 16^2 dataset with a mask under an 8 x 16 lat-long map, written by
    dataset.write (no rendering: nothing here looks at the pixels)."""
    tmp = tmp_path_factory.mktemp("trust")
    rng = np.random.default_rng(22)
    env = tmp / "env.exr"
    fio.write_envmap(env, envmap.LatLong((rng.random((8, 16, 3)) + 0.1).astype(np.float32)))
    return dataset.write(
        tmp / "ds",
        [rng.random((RES, RES, 3)).astype(np.float32)],
        datasets.orbit_cameras(1),
        mesh={"generator": "uv_sphere", "args": {"n_lat": 4, "n_lon": 8}},
        environment=env,
        masks=[np.ones((RES, RES), bool)],
        truth=TRUTH,
    )


@pytest.fixture
def root(base, tmp_path) -> Path:
    """A fresh copy of the dataset; ``tmp_path / "outside"`` holds ``secret.txt`` beside it."""
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.txt").write_text("the user's file")
    return Path(shutil.copytree(base, tmp_path / "ds"))


def _secret(root: Path) -> Path:
    return root.parent / "outside" / "secret.txt"


def _edit(root: Path, change) -> None:
    path = root / "scene.json"
    scene = json.loads(path.read_text())
    change(scene)
    path.write_text(json.dumps(scene))


def _listing(folder: Path) -> list[str]:
    """Every entry below ``folder``, temporaries (dot names) included."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _fit(argv, capsys) -> tuple[int, str]:
    # --max-steps 2: refused runs end before fitting; this only bounds the old code's run.
    code = cli.main(["fit", *map(str, argv), "--max-steps", "2"])
    return code, capsys.readouterr().err


# ---- writes: nothing outside --out, nothing through a link the dataset holds -------------------


def test_fit_refuses_an_output_file_linked_out_of_the_output_folder(root, capsys):
    (root / "fit").mkdir()
    (root / "fit" / "report.json").symlink_to(_secret(root))
    code, err = _fit([root], capsys)
    assert code == 2, err
    assert "fresnelfit: error:" in err and "report.json is a symbolic link" in err
    assert "outside the output folder" in err
    assert _secret(root).read_text() == "the user's file"
    assert _listing(root / "fit") == ["report.json"]  # no output, no temporary


@pytest.mark.parametrize(
    "link,out",
    [
        ("fit", None),  # the default DATASET/fit, shipped as a link to a folder elsewhere
        ("fit", "fit"),  # the same, named
        ("sub", "sub/out"),  # a folder on the way is the link
        ("sub", "sub/../fit"),  # ... also when ".." comes after it (the link's parent)
    ],
)
def test_fit_refuses_an_output_folder_reached_through_a_link_in_the_dataset(
    root, capsys, link, out
):
    elsewhere = root.parent / "outside"
    (root / link).symlink_to(elsewhere, target_is_directory=True)
    before = _listing(root.parent)
    argv = [root] if out is None else [root, "--out", root / out]
    code, err = _fit(argv, capsys)
    assert code == 2, err
    assert f"{root / link} is a symbolic link inside the dataset" in err
    assert _listing(root.parent) == before  # nothing written anywhere (no folder made)
    assert _secret(root).read_text() == "the user's file"


def _rename_view(root: Path, name: str) -> Path:
    """Make the view image (an EXR, known by its content) be called ``name``."""
    os.replace(root / "view_000.exr", root / name)
    _edit(root, lambda s: s["views"][0].update(image=name))
    return root / name


def _hard_link_in_fit(root: Path) -> list[str]:
    (root / "fit").mkdir()
    os.link(root / "view_000.exr", root / "fit" / "observed_000.png")
    return [root]


def _symlink_in_out(root: Path) -> list[str]:
    (root / "report.json").symlink_to("view_000.exr")  # stays inside --out: it is an input
    return [root, "--out", root]


def _named_like_output(root: Path) -> list[str]:
    _rename_view(root, "fitted_000.png")
    return [root, "--out", root]


def _mesh_file_named_like_output(root: Path) -> list[str]:
    (root / "object.obj").write_text("mtllib report.json\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (root / "report.json").write_text("newmtl m\nKd 1 1 1\n")  # what the mesh reads
    _edit(root, lambda s: s.update(mesh={"file": "object.obj"}))
    return [root, "--out", root]


@pytest.mark.parametrize(
    "setup", [_named_like_output, _hard_link_in_fit, _symlink_in_out, _mesh_file_named_like_output]
)
def test_fit_refuses_outputs_that_are_the_datasets_inputs(root, capsys, setup):
    argv = setup(root)
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    listing = _listing(root)
    code, err = _fit(argv, capsys)
    assert code == 2, err
    assert "would overwrite the input" in err and "choose another --out folder" in err
    assert _listing(root) == listing
    assert {p: p.read_bytes() for p in before} == before


# ---- reads: every file opened is a regular file inside the dataset ------------------------------


def _faces(root: Path, kind: str, pattern: str) -> None:
    """The environment as a multi-file map (``pattern`` with {face} or {half}) in ``root``."""
    m = fio.read_envmap(root / "environment.exr")
    fio.write_envmap(root / pattern, envmap.resample(m, kind, 4))
    _edit(root, lambda s: s.update(environment={"file": pattern}))


PATTERNS = pytest.mark.parametrize(
    "kind,pattern,name",
    [
        ("cube", "env_{face}.exr", "env_nx.exr"),
        ("dual_paraboloid", "env_{half}.exr", "env_back.exr"),
    ],
)


@PATTERNS
def test_an_environment_pattern_reads_its_expanded_files(root, kind, pattern, name):
    _faces(root, kind, pattern)
    ds = dataset.read(root)
    assert ds.envmap.kind == kind
    assert (root / name).resolve() in ds.files


@PATTERNS
def test_an_environment_file_linked_outside_is_refused_after_expansion(root, kind, pattern, name):
    _faces(root, kind, pattern)
    # The pattern's literal name, which the old check looked at instead, is a regular file.
    (root / pattern).write_bytes(b"")
    os.replace(root / name, root.parent / "outside" / name)
    (root / name).symlink_to(root.parent / "outside" / name)
    with pytest.raises(dataset.DatasetError, match=rf"environment\.file: '{name}' is outside"):
        dataset.read(root)


def test_scene_json_linked_outside_is_refused(root):
    os.replace(root / "scene.json", root.parent / "outside" / "scene.json")
    (root / "scene.json").symlink_to(root.parent / "outside" / "scene.json")
    with pytest.raises(dataset.DatasetError, match=r"scene\.json: 'scene\.json' is outside"):
        dataset.read(root)


@pytest.mark.parametrize(
    "name,field", [("view_000.exr", r"views\[0\]\.image"), ("mask_000.exr", r"views\[0\]\.mask")]
)
def test_a_pipe_is_refused_not_opened(root, name, field):
    (root / name).unlink()
    os.mkfifo(root / name)  # opening it would wait for a writer for ever
    with pytest.raises(dataset.DatasetError, match=rf"{field}: '{name}' is not a regular file"):
        dataset.read(root)


OBJ = "mtllib {mtl}\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n" + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
OBJ += "usemtl m\nf 1/1 2/2 3/3 4/4\n"


def _obj(root: Path, mtl: str) -> Path:
    (root / "object.obj").write_text(OBJ.format(mtl=mtl))
    _edit(root, lambda s: s.update(mesh={"file": "object.obj"}))
    return root / "object.obj"


def test_a_mesh_reads_its_own_files_inside_the_dataset(root):
    path = _obj(root, "object.mtl")
    (root / "object.mtl").write_text("newmtl m\nmap_Kd tex.png\n")
    fio.write_png(root / "tex.png", np.full((2, 2, 3), 0.5, np.float32))
    ds = dataset.read(root)
    # The same mesh as fresnelfit.mesh.load gives (dataset.read loads it itself, confined).
    ref = _mesh.load(path)
    np.testing.assert_array_equal(np.asarray(ds.mesh.vertices), np.asarray(ref.vertices))
    np.testing.assert_array_equal(np.asarray(ds.mesh.faces), np.asarray(ref.faces))
    np.testing.assert_array_equal(np.asarray(ds.mesh.uvs), np.asarray(ref.uvs))
    for name in ("object.obj", "object.mtl", "tex.png"):
        assert (root / name).resolve() in ds.files


def _mtl_outside(root: Path) -> str:
    (root.parent / "outside" / "secret.mtl").write_text("newmtl m\nKd 1 0 0\n")
    return "../outside/secret.mtl"


def _mtl_linked_outside(root: Path) -> str:
    (root.parent / "outside" / "secret.mtl").write_text("newmtl m\nKd 1 0 0\n")
    (root / "object.mtl").symlink_to(root.parent / "outside" / "secret.mtl")
    return "object.mtl"


def _mtl_absolute(root: Path) -> str:
    return str(_secret(root))


def _texture_outside(root: Path) -> str:
    (root / "object.mtl").write_text(f"newmtl m\nmap_Kd {_secret(root)}\n")
    return "object.mtl"


@pytest.mark.parametrize(
    "setup", [_mtl_outside, _mtl_linked_outside, _mtl_absolute, _texture_outside]
)
def test_a_mesh_cannot_name_files_outside_the_dataset(root, setup):
    _obj(root, setup(root))
    with pytest.raises(dataset.DatasetError, match=r"mesh\.file: '.*' is outside the dataset"):
        dataset.read(root)


# ---- scene.json nesting and masks ---------------------------------------------------------------


@pytest.mark.parametrize("depth", [100_000, 200])  # past json's recursion limit; past ours only
def test_a_deeply_nested_scene_is_a_dataset_error(root, capsys, depth):
    text = json.dumps(json.loads((root / "scene.json").read_text()))
    (root / "scene.json").write_text(text[:-1] + ', "x": ' + "[" * depth + "]" * depth + "}")
    with pytest.raises(dataset.DatasetError, match=r"scene\.json: lists and objects nested more"):
        dataset.read(root)
    code, err = _fit([root], capsys)
    assert code == 2 and "scene.json: lists and objects nested more" in err, err


@pytest.mark.parametrize("bad", [np.nan, 0.4, 0.5000001, 2.0, -1.0])
def test_masks_hold_only_zero_and_one(root, bad):
    mask = np.ones((RES, RES, 1), np.float32)
    mask[:4] = 0
    fio.write_exr(root / "mask_000.exr", mask)
    got = dataset.read(root).masks[0]
    np.testing.assert_array_equal(got, mask[..., 0] == 1)
    mask[5, 3:6] = bad  # three pixels neither 0 nor 1
    fio.write_exr(root / "mask_000.exr", mask)
    with pytest.raises(
        dataset.DatasetError,
        match=rf"views\[0\]\.mask: mask_000\.exr: 3 of {RES * RES} pixels are neither 0 nor 1 "
        r"\(first at row 5, column 3",
    ):
        dataset.read(root)


# ---- fields a fit would trip on later are refused here, naming scene.json -----------------------


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s["truth"].update(kd=[0.1, 0.2]), r"truth.kd: expected one number or 3"),
        (lambda s: s.update(version=True), r"version: expected 1, got True"),
        (lambda s: s.update(supersample=65), r"supersample: expected an integer from 1 to 64"),
        (lambda s: s["environment"].update(irradiance="bogus"), r"irradiance: expected one of"),
        (lambda s: s["environment"].update(specular=7), r"specular: expected one of"),
        (lambda s: s["environment"].update(bands=10**6), r"bands: expected an integer from 0"),
    ],
)
def test_fields_a_fit_needs_are_checked_when_read(root, change, message):
    _edit(root, change)
    with pytest.raises(dataset.DatasetError, match=r"scene\.json.*" + message):
        dataset.read(root)


def test_an_image_with_nan_is_refused_when_read(root):
    image, _ = fio.read_exr(root / "view_000.exr")
    image = np.array(image)
    image[3, 4, 0] = np.nan
    fio.write_exr(root / "view_000.exr", image)
    with pytest.raises(dataset.DatasetError, match=r"views\[0\]\.image: view_000\.exr has 1 NaN"):
        dataset.read(root)


def test_an_output_that_is_a_folder_is_refused_before_fitting(root, capsys, monkeypatch):
    from fresnelfit import fit

    (root / "fit" / "report.json").mkdir(parents=True)

    def no_fit(*args, **kwargs):
        raise AssertionError("the fit ran before its outputs were checked")

    monkeypatch.setattr(fit, "fit", no_fit)
    code, err = _fit([root], capsys)
    assert code == 2 and "is a folder" in err


def test_a_refused_mesh_texture_prints_one_line_not_a_traceback(root, caplog):
    # A PLY naming a texture outside the dataset: trimesh logs its own traceback when the
    # (refusing) resolver cannot give it the image; only the refusal is shown.
    (root.parent / "outside" / "tex.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    ply = (
        "ply\nformat ascii 1.0\ncomment TextureFile ../outside/tex.png\nelement vertex 3\n"
        "property float x\nproperty float y\nproperty float z\nproperty float s\n"
        "property float t\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n"
    )
    (root / "object.ply").write_text(ply)
    _edit(root, lambda s: s.update(mesh={"file": "object.ply"}))
    with caplog.at_level("DEBUG"), pytest.raises(dataset.DatasetError, match="outside the dataset"):
        dataset.read(root)
    # (With no logging set up, as in the CLI, Python prints such records with the traceback.)
    assert [r.getMessage() for r in caplog.records if r.name.startswith("trimesh")] == []


# ---- each file is opened once: what was checked is what is read (audit 2, ND01/ND02) ----------


def _swap_after(monkeypatch, owner, name: str, target: Path, swap) -> list:
    """Patch ``owner.name`` (os.stat, os.path.realpath) so that its first call on ``target``
    runs ``swap()`` before returning: the dataset's owner replacing a file between the check
    and the open, deterministically.  Returns a list that holds True once it has swapped."""
    real, swapped = getattr(owner, name), []

    def patched(p, *args, **kwargs):
        out = real(p, *args, **kwargs)
        if not swapped and isinstance(p, str | os.PathLike) and Path(os.fspath(p)) == target:
            swapped.append(True)
            swap()
        return out

    monkeypatch.setattr(owner, name, patched)
    return swapped


def _link_to(path: Path, target: Path) -> None:
    """Replace ``path`` by a symbolic link to ``target`` in one rename (as the audit's flipper)."""
    link = path.with_name(".swap")
    link.symlink_to(target)
    os.replace(link, path)


def _outside_copy(root: Path, name: str) -> Path:
    """A file outside the dataset that reads as well as ``name`` does, with other contents:
    images of 7.0, an all-zero mask, another mesh or material."""
    out = root.parent / "outside" / name
    if name.endswith(".exr"):
        image, _ = fio.read_exr(root / name)
        fio.write_exr(out, np.full(image.shape, 0.0 if "mask" in name else 7.0, np.float32))
    elif name.endswith(".obj"):
        out.write_text(OBJ.format(mtl="object.mtl").replace("v 1 1 0", "v 2 2 0"))
    else:
        out.write_text("newmtl m\nKd 1 0 0\n")
    return out


@pytest.mark.parametrize(
    "name,field",
    [
        ("view_000.exr", r"views\[0\]\.image"),
        ("mask_000.exr", r"views\[0\]\.mask"),
        ("environment.exr", r"environment\.file"),
        ("env_nx.exr", r"environment\.file"),  # one face of env_{face}.exr
        ("object.obj", r"mesh\.file"),
        ("object.mtl", r"mesh\.file"),  # read by the mesh's resolver
    ],
)
def test_a_file_replaced_by_a_link_after_its_check_is_not_read(root, monkeypatch, name, field):
    if name == "env_nx.exr":
        _faces(root, "cube", "env_{face}.exr")
    if name.startswith("object"):
        _obj(root, "object.mtl")
        (root / "object.mtl").write_text("newmtl m\nKd 0.5 0.5 0.5\n")
    secret = _outside_copy(root, name)
    path = root / name
    swapped = _swap_after(
        monkeypatch, os, "stat", Path(os.path.realpath(path)), lambda: _link_to(path, secret)
    )
    # Before, the file was opened again by name after the check, through the new link: the
    # outside file's pixels (or mesh) came back.
    with pytest.raises(
        dataset.DatasetError, match=rf"{field}: '{name}' was replaced by a symbolic link after"
    ):
        dataset.read(root)
    assert swapped and path.is_symlink()


def _view_in_folder(root: Path) -> Path:
    """The view image moved to ``views/view_000.exr``; an outside folder holding an image of
    the same name, ``elsewhere/view_000.exr``, of 7.0."""
    (root / "views").mkdir()
    os.replace(root / "view_000.exr", root / "views" / "view_000.exr")
    _edit(root, lambda s: s["views"][0].update(image="views/view_000.exr"))
    (root.parent / "elsewhere").mkdir()
    fio.write_exr(root.parent / "elsewhere" / "view_000.exr", np.full((RES, RES, 3), 7.0))
    return root.parent / "elsewhere"


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc/self/fd (Linux)")
def test_a_folder_replaced_by_a_link_while_the_path_is_checked_is_not_read(root, monkeypatch):
    elsewhere = _view_in_folder(root)

    def swap():  # after the links were followed, before the file is looked at
        os.replace(root / "views", root / "views.old")
        (root / "views").symlink_to(elsewhere)

    swapped = _swap_after(monkeypatch, os.path, "realpath", root / "views/view_000.exr", swap)
    # The file's own name is no link (O_NOFOLLOW passes) and it is the file stat saw: only
    # where the open file lies shows that it is outside.
    with pytest.raises(
        dataset.DatasetError,
        match=r"views\[0\]\.image: 'views/view_000\.exr' is outside the dataset folder \(it "
        rf"was opened at {elsewhere}/view_000\.exr\)",
    ):
        dataset.read(root)
    assert swapped


def test_an_error_while_following_links_is_a_dataset_error(root, monkeypatch):
    # os.path.realpath raises EINVAL when a link it found is a file by the time it reads it
    # (the audit's flipper: "OSError: [Errno 22] Invalid argument", not a DatasetError).
    real, path = os.path.realpath, root / "view_000.exr"

    def racing(p, *args, **kwargs):
        if Path(os.fspath(p)) == path:
            raise OSError(errno.EINVAL, "Invalid argument", str(p))
        return real(p, *args, **kwargs)

    monkeypatch.setattr(os.path, "realpath", racing)
    with pytest.raises(
        dataset.DatasetError,
        match=r"views\[0\]\.image: cannot follow the links to 'view_000\.exr': Invalid argument",
    ):
        dataset.read(root)


# ---- file names scene.json may hold, and images it may name (audit 2, ND04, ND36) ---------------


def test_a_file_name_no_file_system_can_hold_is_a_dataset_error(root):
    # "\ud800" is valid JSON but no file name (a lone surrogate cannot be encoded).
    _edit(root, lambda s: s["views"][0].update(image="\ud800.exr"))
    with pytest.raises(
        dataset.DatasetError, match=r"views\[0\]\.image: '\\ud800\.exr' is not a valid file name"
    ):
        dataset.read(root)


def test_a_file_name_that_is_not_utf8_is_read(root):
    # The file b"\xff.exr" is "\udcff.exr" to Python (and in scene.json).
    image, _ = fio.read_exr(root / "view_000.exr")
    os.rename(root / "view_000.exr", os.fsencode(root) + b"/\xff.exr")
    _edit(root, lambda s: s["views"][0].update(image="\udcff.exr"))
    ds = dataset.read(root)
    np.testing.assert_array_equal(ds.images[0], image)
    assert Path(os.fsdecode(os.fsencode(root) + b"/\xff.exr")).resolve() in ds.files


def test_an_image_whose_data_window_is_not_its_display_window_is_refused(root):
    # The middle 8 x 8 of the view stored as the data window of a 16 x 16 frame: read before as
    # an 8 x 8 image (a fit then failed with a large misfit blamed on the camera or model).
    import OpenEXR

    image, _ = fio.read_exr(root / "view_000.exr")
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "displayWindow": (np.array([0, 0], np.int32), np.array([RES - 1] * 2, np.int32)),
        "dataWindow": (np.array([4, 4], np.int32), np.array([11, 11], np.int32)),
    }
    with OpenEXR.File(header, {"RGB": np.ascontiguousarray(image[4:12, 4:12])}) as f:
        f.write(str(root / "view_000.exr"))
    with pytest.raises(
        dataset.DatasetError,
        match=r"views\[0\]\.image: cannot read view_000\.exr: .*the data window \(columns 4 to "
        r"11, rows 4 to 11\) is not the display window \(columns 0 to 15, rows 0 to 15\)",
    ):
        dataset.read(root)
