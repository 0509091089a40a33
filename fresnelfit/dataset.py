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
  :class:`fresnelfit.shading.Environment`).
* ``views``: the image file, the camera's GL ``view`` (world to eye) and ``projection``
  (:class:`fresnelfit.camera.Camera`), row-major nested lists; an optional ``mask`` (an EXR
  whose first channel is 1 where pixels are fitted and 0 elsewhere; any other value, NaN
  included, is refused).  All images share one size.
* ``shader``: ``"coated"`` or ``"plastic"``; ``supersample``: samples per pixel side the images
  were resolved with (as :func:`fresnelfit.render.render`).
* ``truth`` (optional: synthetic data) and ``guess`` (optional: a starting point): materials as
  ``{"kd", "ks", "exponent" (null for a mirror), "fresnel": {"model": "dielectric", "ior",
  "ior_outside"} | {"model": "schlick", "r0"} | {"model": "conductor", "eta", "k",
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
import math
import os
import re
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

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
_MAX_SUPERSAMPLE = 64  # as fresnelfit.render
_MAX_BANDS = 32  # SH bands of an environment's irradiance (32^2 coefficients per channel)
# The deepest nesting of lists and objects scene.json may have (a valid one has 5: the rows of
# a view's matrix); deeper ones are refused before Python's recursion limit is near.
_MAX_DEPTH = 32
_GENERATORS = ("uv_sphere", "icosphere", "torus", "box", "plane")
_SHADERS = ("coated", "plastic")
_MODELS = {
    "dielectric": ("ior", "ior_outside"),
    "schlick": ("r0",),
    "conductor": ("eta", "k", "ior_outside"),
}


class DatasetError(ValueError):
    """A dataset that cannot be read: the message names the file and the field."""


@dataclasses.dataclass
class Dataset:
    """A dataset read by :func:`read`: ``images`` ``[H, W, C]`` float32 per view, ``cameras``,
    ``masks`` (bool ``[H, W]`` or ``None`` per view), ``mesh``, ``envmap`` (the map as read, or
    resampled as ``scene.json`` asks), ``environment`` (the
    :class:`~fresnelfit.shading.Environment` options), ``shader``, ``supersample``, ``truth``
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
        """The :class:`~fresnelfit.shading.Environment` to shade this dataset with."""
        from . import shading

        return shading.Environment(self.envmap, **self.environment_options)


# ---- reading ------------------------------------------------------------------------------


def _fail(where: str, message: str):
    raise DatasetError(f"{where}: {message}")


def _field(where: str, key: str) -> str:
    """``where.key``, or ``where key`` for a top-level field (``where`` ends in ``:``)."""
    return f"{where} {key}" if where.endswith(":") else f"{where}.{key}"


def _get(d: dict, key: str, where: str, kind=None, required: bool = True):
    if not isinstance(d, dict):
        _fail(where, f"expected an object, got {type(d).__name__}")
    if key not in d:
        if required:
            _fail(_field(where, key), "missing")
        return None
    value = d[key]
    if kind is not None and not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        _fail(_field(where, key), f"expected {names}, got {value!r}")
    return value


def _open(root: Path, path: Path, where: str, shown: str, *, missing_ok: bool = False):
    """``(resolved path, open binary file)`` of ``path`` if it is a regular file inside the
    dataset folder ``root``, opened once (:func:`fresnelfit.io._open.open_inside`: read only
    from that descriptor); a :class:`DatasetError` at ``where`` naming ``shown`` otherwise.  A
    missing file is refused too, unless ``missing_ok`` (``FileNotFoundError``)."""
    from .io._open import Refused, open_inside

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


def _nesting(value) -> int:
    """How deeply lists and objects nest in a parsed JSON value (1 for ``[]``), counted without
    recursion and only up to one level past :data:`_MAX_DEPTH`."""
    deepest, stack = 0, [(value, 1)]
    while stack and deepest <= _MAX_DEPTH:
        v, depth = stack.pop()
        if isinstance(v, dict | list):
            deepest = max(deepest, depth)
            stack.extend((c, depth + 1) for c in (v.values() if isinstance(v, dict) else v))
    return deepest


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


def _number(x, where: str, *, lo: float | None = None, lo_open: bool = False) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        _fail(where, f"expected a finite number, got {x!r}")
    if lo is not None and (x <= lo if lo_open else x < lo):
        _fail(where, f"expected a number {'>' if lo_open else '>='} {lo:g}, got {x!r}")
    return float(x)


def _numbers(x, where: str, **check):
    """A number or a list of numbers (one per channel)."""
    if isinstance(x, list):
        if not x:
            _fail(where, "expected a number or a non-empty list of numbers, got []")
        return np.array([_number(v, f"{where}[{i}]", **check) for i, v in enumerate(x)])
    return _number(x, where, **check)


def _matrix(x, where: str) -> np.ndarray:
    ok = isinstance(x, list) and len(x) == 4 and all(isinstance(r, list) and len(r) == 4 for r in x)
    if not ok:
        _fail(where, f"expected a 4x4 matrix as 4 lists of 4 numbers, got {x!r:.80}")
    return np.array(
        [[_number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(x)]
    )


def material_from_json(d: dict, where: str = "material"):
    """A :class:`~fresnelfit.shading.Material` from its ``scene.json`` form (module
    docstring); :class:`DatasetError` names ``where`` and the field for a bad one."""
    from . import shading

    kd = _numbers(_get(d, "kd", where), f"{where}.kd", lo=0.0)
    ks = _numbers(d.get("ks", 1.0), f"{where}.ks", lo=0.0)
    exponent = d.get("exponent")
    if exponent is not None:
        exponent = _number(exponent, f"{where}.exponent", lo=0.0, lo_open=True)
    fd = _get(d, "fresnel", where, dict)
    model = _get(fd, "model", f"{where}.fresnel", str)
    if model not in _MODELS:
        _fail(f"{where}.fresnel.model", f"expected one of {list(_MODELS)}, got {model!r}")
    values = {}
    for name in _MODELS[model]:
        field = f"{where}.fresnel.{name}"
        if name == "ior_outside":
            values[name] = _numbers(fd.get(name, 1.0), field, lo=0.0, lo_open=True)
        else:
            values[name] = _numbers(_get(fd, name, f"{where}.fresnel"), field, lo=0.0, lo_open=True)
    if model == "schlick" and np.any(np.asarray(values["r0"]) >= 1):
        _fail(f"{where}.fresnel.r0", f"expected values in (0, 1), got {fd['r0']!r}")
    cls = {
        "dielectric": shading.Dielectric,
        "schlick": shading.Schlick,
        "conductor": shading.Conductor,
    }[model]
    try:
        return shading.Material(kd, ks, exponent, cls(**values))
    except (ValueError, TypeError) as err:
        raise DatasetError(f"{where}: {err}") from None


def material_to_json(material) -> dict:
    """The ``scene.json`` form of a Material with a Dielectric, Schlick or Conductor model."""
    from . import shading

    def num(x):
        a = np.asarray(x, np.float64)
        return float(a) if a.ndim == 0 else [float(v) for v in a.ravel()]

    f = material.fresnel
    if isinstance(f, shading.Dielectric):
        fd = {"model": "dielectric", "ior": num(f.ior), "ior_outside": num(f.ior_outside)}
    elif isinstance(f, shading.Schlick):
        fd = {"model": "schlick", "r0": num(f.r0)}
    elif isinstance(f, shading.Conductor):
        fd = {
            "model": "conductor",
            "eta": num(f.eta),
            "k": num(f.k),
            "ior_outside": num(f.ior_outside),
        }
    else:
        raise TypeError(
            "a dataset material's fresnel must be a Dielectric, Schlick or Conductor; got "
            f"{type(f).__name__}"
        )
    exponent = None if material.exponent is None else float(material.exponent)
    return {"kd": num(material.kd), "ks": num(material.ks), "exponent": exponent, "fresnel": fd}


def _load_mesh(root: Path, path: Path, f, where: str, files: list):
    """The mesh file ``path`` read from its open file ``f`` (:func:`fresnelfit.mesh.load`'s
    steps), every file the mesh names read once from inside the dataset and added to
    ``files`` (:func:`fresnelfit.io._open.confined_resolver`)."""
    from .io._open import confined_resolver, load_mesh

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
    from . import mesh as _mesh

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
    from .io.openexr import _read_exr_stream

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


def _environment_options(env: dict, where: str) -> dict:
    """The ``irradiance``, ``bands`` and ``specular`` options of the environment object,
    checked here so that a bad one names scene.json (not a later Environment)."""
    from . import shading

    options = {key: env[key] for key in ("irradiance", "bands", "specular") if key in env}
    for key, allowed in (("irradiance", shading._IRRADIANCE), ("specular", shading._SPECULAR)):
        if key in options and options[key] not in allowed:
            _fail(f"{where}.{key}", f"expected one of {list(allowed)}, got {options[key]!r}")
    bands = options.get("bands", 2)
    if isinstance(bands, bool) or not isinstance(bands, int) or not 0 <= bands <= _MAX_BANDS:
        _fail(f"{where}.bands", f"expected an integer from 0 to {_MAX_BANDS}, got {bands!r}")
    return options


def _check_channels(d: dict, channels: int, where: str) -> None:
    """Per-channel material values (``kd``, ``ks``, the Fresnel parameters) must have one
    value, or one per channel of the images."""
    fields = [(f"{where}.{k}", d.get(k)) for k in ("kd", "ks")]
    fresnel = d.get("fresnel") if isinstance(d.get("fresnel"), dict) else {}
    fields += [(f"{where}.fresnel.{k}", v) for k, v in fresnel.items() if k != "model"]
    for field, value in fields:
        if isinstance(value, list) and len(value) not in (1, channels):
            _fail(
                field,
                f"expected one number or {channels} (one per image channel), got {len(value)}",
            )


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
    from . import envmap
    from .io.maps import _build_map, _input_paths, _read_arrays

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
    from . import camera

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
    if shader not in _SHADERS:
        _fail(f"{where}: shader", f"expected one of {list(_SHADERS)}, got {shader!r}")
    k = scene.get("supersample", 1)
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= _MAX_SUPERSAMPLE:
        _fail(
            f"{where}: supersample", f"expected an integer from 1 to {_MAX_SUPERSAMPLE}, got {k!r}"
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
    from . import io as fio

    target = Path(path)
    if shader not in _SHADERS:
        raise ValueError(f"shader must be one of {_SHADERS}; got {shader!r}")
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
            fio.write_exr(tmp / name, np.asarray(image, np.float32))
            v = {
                "image": name,
                "view": np.asarray(cam.view, np.float64).tolist(),
                "projection": np.asarray(cam.projection, np.float64).tolist(),
            }
            if masks[i] is not None:
                v["mask"] = f"mask_{i:03d}.exr"
                fio.write_exr(tmp / v["mask"], np.asarray(masks[i], np.float32)[..., None])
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
            warnings.simplefilter("ignore", fio.NegativeRadianceWarning)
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
