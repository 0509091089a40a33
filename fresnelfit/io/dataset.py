r"""Fitting datasets on disk: images of one object under a known environment, with the scene.

A dataset is a folder holding ``scene.json``, the view images (OpenEXR, linear radiance, row 0
at the top as everywhere in fresnelfit), the environment map file and, optionally, masks and a
mesh file.  :func:`write` makes one (``data_synth.datasets`` writes synthetic ones), :func:`read`
reads and checks one, and ``fresnelfit fit DATASET_DIR`` fits it.

**scene.json** (``"format": "fresnelfit-dataset"``, ``"version": 1``)::

    {
      "format": "fresnelfit-dataset", "version": 1,
      "mesh": {"generator": "uv_sphere", "args": {"n_lat": 32, "n_lon": 64}},
      "environment": {"file": "environment.exr",
                      "resample": {"kind": "cube", "resolution": 16, "supersample": 2}},
      "shader": "coated",
      "views": [{"image": "view_000.exr",
                 "view": [[...4 numbers...], ...4 rows...],
                 "projection": [[...], ...],
                 "mask": "mask_000.exr"}],
      "supersample": 1,
      "truth": {"kd": 0.35, "ks": 1.0, "exponent": 40.0,
                "fresnel": {"model": "dielectric", "ior": 1.6}},
      "guess": {...}
    }

* ``mesh``: ``{"file": "object.obj"}`` (OBJ, PLY, glTF, GLB through trimesh; smooth vertex
  normals are computed) or ``{"generator": NAME, "args": {...}}`` with ``NAME`` one of
  ``uv_sphere``, ``icosphere``, ``torus``, ``box``, ``plane`` (:mod:`fresnelfit.mesh`).
* ``environment``: ``file`` (read with :func:`fresnelfit.io.read_envmap`; optional ``layout``,
  ``convention``); optional ``resample`` (:func:`fresnelfit.envmap.resample` before shading,
  keeping the exact Phong sum affordable), ``irradiance``, ``bands``, ``specular`` (as
  :class:`fresnelfit.lighting.Environment`).
* ``views``: the image file, the camera's GL ``view`` (world to eye) and ``projection``
  (:class:`fresnelfit.camera.Camera`), row-major nested lists; an optional ``mask`` (an EXR
  whose first channel is 1 where pixels are fitted and 0 elsewhere; any other value, NaN
  included, is refused).  All images share one size.
* ``shader``: ``"coated"`` or ``"plastic"``; ``supersample``: samples per pixel side the images
  were resolved with (as :func:`fresnelfit.render.render`).
* ``truth`` (optional: synthetic data) and ``guess`` (optional: a starting point): materials as
  ``{"kd", "ks", "exponent" (null for a mirror), "fresnel": {"model": "dielectric", "ior",
  "ior_outside"} | {"model": "schlick", "r0"} | {"model": "conductor", "ior", "k",
  "ior_outside"}}``; ``kd``, ``ks`` and the Fresnel parameters are numbers or one per channel.

A malformed dataset raises :class:`DatasetError` (a ``ValueError``) naming the file and the
field; so does a ``scene.json`` nesting lists and objects more than 32 levels deep.

**What a dataset can make** :func:`read` **open.**  Paths in ``scene.json`` are relative to the
dataset folder.  Every file :func:`read` opens (``scene.json``; each file of the environment
map, all six or two after ``{face}``/``{half}`` expansion; the mesh file and every file the
mesh reader asks for: an OBJ's ``mtllib`` and textures, glTF buffers and images, a PLY's
texture; the images; the masks) is first resolved with every symbolic link followed
(``os.path.realpath``) and refused with a :class:`DatasetError` naming the field and the file
unless it is a regular file (not a folder, pipe or device) inside the dataset folder's resolved
path.  Links that stay inside are followed; nothing outside is read.  Each file is opened once,
and read only through that descriptor: the resolved path is opened without following a link at
its end and must still be the file that was checked (same device and inode) and lie inside the
folder, so a file or folder swapped for a link while it is read is refused (a
:class:`DatasetError`, as is any error of the file system).  A name that is no valid file name
(a lone surrogate) is refused; an OpenEXR image whose data window is not its display window
too.  :attr:`Dataset.files`
lists the files read: ``fresnelfit fit`` refuses an output that is one of them (also through a
link or a hard link), one that a link leads out of its output folder, and an output folder
inside the dataset that is, or is reached through, a link there.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .. import camera, envmap, lighting, shading
from .. import mesh as _mesh
from ..render.scene import MAX_SUPERSAMPLE
from ._common import NegativeRadianceWarning
from ._open import Refused, confined_resolver, load_mesh, open_inside
from ._scene_json import (
    _MAX_DEPTH,
    DatasetError,
    _check_channels,
    _environment_options,
    _fail,
    _get,
    _matrix,
    _nesting,
    material_from_json,
    material_to_json,
    strategies,
)
from .maps import _build_map, _input_paths, _read_arrays
from .openexr import _read_exr_stream, write_exr

__all__ = [
    "FORMAT",
    "VERSION",
    "Dataset",
    "DatasetError",
    "material_from_json",
    "material_to_json",
    "read",
    "write",
]

FORMAT = "fresnelfit-dataset"
VERSION = 1
SCENE = "scene.json"
_GENERATORS = ("uv_sphere", "icosphere", "torus", "box", "plane")


@dataclasses.dataclass
class Dataset:
    """A dataset read by :func:`read`: ``images`` ``[H, W, C]`` float32 per view, ``cameras``,
    ``masks`` (bool ``[H, W]`` or ``None`` per view), ``mesh``, ``envmap`` (the map as read, or
    resampled as ``scene.json`` asks), ``environment`` (the
    :class:`~fresnelfit.lighting.Environment` options), ``shader``, ``supersample``, ``truth``
    and ``guess`` (Materials or ``None``), ``root``, the raw ``scene`` dict and ``files``:
    every file that was read, resolved (``scene.json``, the environment's, the mesh's, the
    images and masks)."""

    root: Path
    scene: dict
    images: list
    cameras: list
    masks: list
    mesh: Any
    envmap: Any
    environment_options: dict
    shader: str
    supersample: int
    truth: Any
    guess: Any
    files: list = dataclasses.field(default_factory=list)

    def environment(self):
        """The :class:`~fresnelfit.lighting.Environment` to shade this dataset with."""
        return lighting.Environment(self.envmap, **strategies(self.environment_options))


# ---- reading ------------------------------------------------------------------------------


def _open(root: Path, path: Path, where: str, shown: str, *, missing_ok: bool = False):
    """``(resolved path, open binary file)`` of ``path`` if it is a regular file inside the
    dataset folder ``root``, opened once (:func:`fresnelfit.io._open.open_inside`: read only
    from that descriptor); a :class:`DatasetError` at ``where`` naming ``shown`` otherwise.  A
    missing file is refused too, unless ``missing_ok`` (``FileNotFoundError``)."""
    try:
        return open_inside(root, path, shown, missing_ok=missing_ok)
    except Refused as err:
        raise DatasetError(f"{where}: {err}") from None


def _name(rel, where: str) -> str:
    if not isinstance(rel, str) or not rel or "\0" in rel:
        _fail(where, f"expected a file name relative to the dataset folder, got {rel!r}")
    return rel


def _file(root: Path, rel, where: str):
    """The file ``rel`` (a name in scene.json) of the dataset in ``root``, opened by
    :func:`_open`."""
    return _open(root, root / _name(rel, where), where, rel)


def _read_bytes(f, where: str, shown: str) -> bytes:
    """All of the open file ``f`` (closed after); an OSError is a DatasetError."""
    try:
        with f:
            return f.read()
    except OSError as err:
        raise DatasetError(f"{where}: cannot read {shown!r}: {err.strerror or err}") from None


def _read_scene(root: Path) -> tuple[Path, dict]:
    """``scene.json`` of the dataset in ``root``: its path and its parsed contents."""
    scene_path = root / SCENE
    if not scene_path.is_symlink() and not scene_path.exists():
        raise DatasetError(f"{root}: not a dataset folder (no {SCENE})")
    _, f = _open(root, scene_path, str(scene_path), SCENE)
    text = _read_bytes(f, str(scene_path), SCENE)
    deep = f"{scene_path}: lists and objects nested more than {_MAX_DEPTH} levels deep"
    try:
        scene = json.loads(text.decode("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{scene_path}: not valid JSON: {err}") from None
    except RecursionError:
        raise DatasetError(deep) from None
    if _nesting(scene) > _MAX_DEPTH:
        raise DatasetError(deep)
    return scene_path, scene


def _load_mesh(root: Path, path: Path, f, where: str, files: list):
    """The mesh file ``path`` read from its open file ``f`` (:func:`fresnelfit.mesh.load`'s
    steps), every file the mesh names read once from inside the dataset and added to
    ``files`` (:func:`fresnelfit.io._open.confined_resolver`)."""
    resolver, refused = confined_resolver(root, path.parent, files)
    # trimesh logs a traceback of its own when a texture the resolver refused cannot be
    # loaded; the refusal is raised below, in one line.
    log = logging.getLogger("trimesh")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        with f:
            mesh = load_mesh(f, path, resolver)
    except (ValueError, OSError) as err:
        raise DatasetError(f"{where}: {refused[0] if refused else err}") from None
    finally:
        log.setLevel(level)
    if refused:
        raise DatasetError(f"{where}: {refused[0]}")
    return mesh


def _read_mesh(root: Path, d, where: str, files: list):
    if not isinstance(d, dict):
        _fail(where, f"expected an object, got {d!r}")
    if "file" in d:
        path, f = _file(root, d["file"], f"{where}.file")
        files.append(path)
        mesh = _load_mesh(root, path, f, f"{where}.file", files)
        try:
            return mesh.with_normals()
        except ValueError as err:
            raise DatasetError(f"{where}.file: {err}") from None
    name = _get(d, "generator", where, str)
    if name not in _GENERATORS:
        _fail(f"{where}.generator", f"expected one of {list(_GENERATORS)} or a file, got {name!r}")
    args = d.get("args", {})
    if not isinstance(args, dict):
        _fail(f"{where}.args", f"expected an object, got {args!r}")
    try:
        return getattr(_mesh, name)(**args)
    except (ValueError, TypeError) as err:
        raise DatasetError(f"{where}.args: {err}") from None


def _read_image(path: Path, f, where: str, *, finite: bool = True) -> np.ndarray:
    """The EXR ``path`` read from its open file ``f`` (closed after)."""
    try:
        with f:
            image, _ = _read_exr_stream(f, path)
    except (ValueError, OSError) as err:
        raise DatasetError(f"{where}: cannot read {path.name}: {err}") from None
    if image.ndim == 2:
        image = image[..., None]
    image = np.asarray(image, np.float32)
    bad = ~np.isfinite(image)
    if finite and bad.any():
        _fail(where, f"{path.name} has {int(bad.sum())} NaN or Inf values")
    return image


def _read_mask(path: Path, f, where: str, shape: tuple) -> np.ndarray:
    """The mask EXR ``path`` (open as ``f``) as bool ``[H, W]``: its first channel, every value
    0 or 1."""
    values = _read_image(path, f, where, finite=False)[..., 0]  # NaN: "neither 0 nor 1" below
    if values.shape != shape:
        _fail(where, f"{path.name} is {list(values.shape)}; the image is {list(shape)}")
    bad = ~((values == 0) | (values == 1))
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        _fail(
            where,
            f"{path.name}: {int(bad.sum())} of {bad.size} pixels are neither 0 nor 1 (first at "
            f"row {r}, column {c}: {values[r, c]}); a mask is 1 where pixels are fitted, else 0",
        )
    return values == 1


def _read_environment(root: Path, env: dict, ew: str, files: list):
    """The environment map of ``scene.json``'s ``environment`` object (``ew`` names it), every
    file it is read from (after ``{face}``/``{half}`` expansion) opened once by :func:`_open`
    and added to ``files``."""
    path = root / _name(_get(env, "file", ew), f"{ew}.file")
    try:
        inputs = _input_paths(path, env.get("layout"))
    except (ValueError, TypeError) as err:
        raise DatasetError(f"{ew}.layout: {err}") from None
    opened: dict = {}
    try:
        for p in inputs:
            real, opened[p] = _open(root, p, f"{ew}.file", os.path.relpath(p, root))
            files.append(real)
        layout, convention = env.get("layout"), env.get("convention")
        try:
            a = _read_arrays(path, layout, "raise", None, convention, opened.__getitem__)
        except (ValueError, OSError) as err:
            raise DatasetError(f"{ew}.file: cannot read {path.name}: {err}") from None
    finally:
        for f in opened.values():
            f.close()
    m = _build_map(a.kind, a.layers, a.rotation, a.convention)
    resample = env.get("resample")
    if resample is not None:
        if not isinstance(resample, dict) or "kind" not in resample:
            _fail(
                f"{ew}.resample", f"expected {{'kind': ..., 'resolution': ...}}, got {resample!r}"
            )
        try:
            m = envmap.resample(
                m,
                resample["kind"],
                resample.get("resolution"),
                supersample=resample.get("supersample", 2),
            )
        except (ValueError, TypeError) as err:
            raise DatasetError(f"{ew}.resample: {err}") from None
    return m


def read(path: str | os.PathLike) -> Dataset:
    """Read and check the dataset in folder ``path`` (module docstring: what it may open).

    **Raises** :class:`DatasetError` for a missing or malformed ``scene.json``, a missing,
    unreadable or wrongly sized image, mask, mesh or environment file, a file that resolves
    outside the folder or is not a regular file, a mask value other than 0 or 1, or a bad field;
    the message names the file and the field (``scene.json: views[2].projection: ...``)."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a dataset folder (no such folder)")
    scene_path, scene = _read_scene(root)
    files = [Path(os.path.realpath(scene_path))]
    where = str(scene_path)
    if not isinstance(scene, dict):
        _fail(where, "expected a JSON object at the top")
    if scene.get("format") != FORMAT:
        _fail(f"{where}: format", f"expected {FORMAT!r}, got {scene.get('format')!r}")
    if type(scene.get("version")) is not int or scene["version"] != VERSION:
        _fail(f"{where}: version", f"expected {VERSION}, got {scene.get('version')!r}")
    shader = scene.get("shader", "coated")
    if shader not in shading.SHADERS:
        _fail(f"{where}: shader", f"expected one of {list(shading.SHADERS)}, got {shader!r}")
    k = scene.get("supersample", 1)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_SUPERSAMPLE:
        _fail(
            f"{where}: supersample", f"expected an integer from 1 to {MAX_SUPERSAMPLE}, got {k!r}"
        )

    env = _get(scene, "environment", f"{where}:", dict)
    m = _read_environment(root, env, f"{where}: environment", files)
    options = _environment_options(env, f"{where}: environment")

    mesh = _read_mesh(root, _get(scene, "mesh", f"{where}:"), f"{where}: mesh", files)
    views = _get(scene, "views", f"{where}:", list)
    if not views:
        _fail(f"{where}: views", "expected at least one view")
    images, cameras, masks = [], [], []
    for i, v in enumerate(views):
        vw = f"{where}: views[{i}]"
        image_path, f = _file(root, _get(v, "image", vw), f"{vw}.image")
        files.append(image_path)
        image = _read_image(image_path, f, f"{vw}.image")
        if images and image.shape != images[0].shape:
            _fail(
                f"{vw}.image",
                f"{image_path.name} is {list(image.shape)}; views[0]'s image is "
                f"{list(images[0].shape)} (every view must have the same size)",
            )
        if image.shape[-1] != m.channels:
            _fail(
                f"{vw}.image",
                f"{image_path.name} has {image.shape[-1]} channels; the environment has "
                f"{m.channels}",
            )
        try:
            cam = camera.Camera(
                _matrix(_get(v, "view", vw), f"{vw}.view"),
                _matrix(_get(v, "projection", vw), f"{vw}.projection"),
            )
        except ValueError as err:
            if isinstance(err, DatasetError):
                raise
            raise DatasetError(f"{vw}: {err}") from None
        mask = None
        if v.get("mask") is not None:
            mask_path, f = _file(root, v["mask"], f"{vw}.mask")
            files.append(mask_path)
            mask = _read_mask(mask_path, f, f"{vw}.mask", image.shape[:2])
        images.append(image)
        cameras.append(cam)
        masks.append(mask)
    truth = guess = None
    if scene.get("truth") is not None:
        truth = material_from_json(scene["truth"], f"{where}: truth")
        _check_channels(scene["truth"], images[0].shape[-1], f"{where}: truth")
    if scene.get("guess") is not None:
        guess = material_from_json(scene["guess"], f"{where}: guess")
        _check_channels(scene["guess"], images[0].shape[-1], f"{where}: guess")
    return Dataset(
        root, scene, images, cameras, masks, mesh, m, options, shader, k, truth, guess, files
    )


# ---- writing ------------------------------------------------------------------------------


def write(
    path: str | os.PathLike,
    images,
    cameras,
    *,
    mesh: dict,
    environment: str | os.PathLike,
    environment_options: dict | None = None,
    shader: str = "coated",
    supersample: int = 1,
    masks=None,
    truth=None,
    guess=None,
    overwrite: bool = False,
) -> Path:
    """Write a dataset folder at ``path`` (module docstring), all or nothing.

    ``images``: ``[H, W, C]`` per view; ``cameras``: one Camera per view; ``mesh``: the
    ``scene.json`` mesh object (a generator, or ``{"file": PATH}`` whose file is copied in);
    ``environment``: the environment map file (copied in); ``environment_options``: the rest
    of the ``environment`` object (``resample``, ``irradiance``, ...); ``masks``: bool
    ``[H, W]`` or ``None`` per view; ``truth``, ``guess``: Materials.  The folder is built
    under a temporary name beside ``path`` and renamed into place when complete; an existing
    ``path`` is refused unless ``overwrite``.  Returns ``path``; :func:`read` checks it."""
    target = Path(path)
    if shader not in shading.SHADERS:
        raise ValueError(f"shader must be one of {shading.SHADERS}; got {shader!r}")
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists; pass overwrite=True to replace it")
    if len(images) != len(cameras):
        raise ValueError(
            f"images and cameras must have the same length; got {len(images)} and {len(cameras)}"
        )
    masks = [None] * len(images) if masks is None else list(masks)
    if len(masks) != len(images):
        raise ValueError(f"masks must have one entry per image; got {len(masks)}")
    env_src = Path(environment)
    if not env_src.is_file():
        raise FileNotFoundError(f"no environment map file at {env_src}")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        mesh = dict(mesh)
        if "file" in mesh:
            src = Path(mesh["file"])
            shutil.copyfile(src, tmp / src.name)
            mesh["file"] = src.name
        env_name = "environment" + "".join(env_src.suffixes[-1:])
        shutil.copyfile(env_src, tmp / env_name)
        views = []
        for i, (image, cam) in enumerate(zip(images, cameras, strict=True)):
            name = f"view_{i:03d}.exr"
            write_exr(tmp / name, np.asarray(image, np.float32))
            v = {
                "image": name,
                "view": np.asarray(cam.view, np.float64).tolist(),
                "projection": np.asarray(cam.projection, np.float64).tolist(),
            }
            if masks[i] is not None:
                v["mask"] = f"mask_{i:03d}.exr"
                write_exr(tmp / v["mask"], np.asarray(masks[i], np.float32)[..., None])
            views.append(v)
        scene = {
            "format": FORMAT,
            "version": VERSION,
            "mesh": mesh,
            "environment": {"file": env_name, **(environment_options or {})},
            "shader": shader,
            "supersample": int(supersample),
            "views": views,
        }
        if truth is not None:
            scene["truth"] = material_to_json(truth)
        if guess is not None:
            scene["guess"] = material_to_json(guess)
        text = json.dumps(scene, indent=1)
        # Innermost lists (matrix rows, colours) on one line each.
        text = re.sub(r"\[\s+([^\[\]{}]+?)\s+\]", lambda m: f"[{' '.join(m[1].split())}]", text)
        (tmp / SCENE).write_text(text + "\n", encoding="utf-8")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NegativeRadianceWarning)
            read(tmp)  # what is written must read back
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
            os.replace(target, old / target.name)
            os.replace(tmp, target)
            shutil.rmtree(old)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target
