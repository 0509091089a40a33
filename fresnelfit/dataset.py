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
  whose first channel is > 0.5 where pixels are fitted).  All images share one size.
* ``shader``: ``"coated"`` or ``"plastic"``; ``supersample``: samples per pixel side the images
  were resolved with (as :func:`fresnelfit.render.render`).
* ``truth`` (optional: synthetic data) and ``guess`` (optional: a starting point): materials as
  ``{"kd", "ks", "exponent" (null for a mirror), "fresnel": {"model": "dielectric", "ior",
  "ior_outside"} | {"model": "schlick", "r0"} | {"model": "conductor", "eta", "k",
  "ior_outside"}}``; ``kd``, ``ks`` and the Fresnel parameters are numbers or one per channel.

Paths are relative to the dataset folder and may not leave it.  A malformed dataset raises
:class:`DatasetError` (a ``ValueError``) naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import json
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
    and ``guess`` (Materials or ``None``), ``root`` and the raw ``scene`` dict."""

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


def _file(root: Path, rel, where: str) -> Path:
    if not isinstance(rel, str) or not rel:
        _fail(where, f"expected a file name relative to the dataset folder, got {rel!r}")
    path = (root / rel).resolve()
    if root.resolve() not in path.parents:
        _fail(where, f"{rel!r} is outside the dataset folder")
    if not path.is_file():
        _fail(where, f"no file {rel!r} in {root}")
    return path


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


def _read_mesh(root: Path, d, where: str):
    from . import mesh as _mesh

    if not isinstance(d, dict):
        _fail(where, f"expected an object, got {d!r}")
    if "file" in d:
        path = _file(root, d["file"], f"{where}.file")
        try:
            return _mesh.load(path).with_normals()
        except (ValueError, OSError) as err:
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


def _read_image(path: Path, where: str) -> np.ndarray:
    from . import io as fio

    try:
        image, _ = fio.read_exr(path)
    except (ValueError, OSError) as err:
        raise DatasetError(f"{where}: cannot read {path.name}: {err}") from None
    if image.ndim == 2:
        image = image[..., None]
    return np.asarray(image, np.float32)


def read(path: str | os.PathLike) -> Dataset:
    """Read and check the dataset in folder ``path`` (module docstring).

    **Raises** :class:`DatasetError` for a missing or malformed ``scene.json``, a missing,
    unreadable or wrongly sized image, mask, mesh or environment file, or a bad field; the
    message names the file and the field (``scene.json: views[2].projection: ...``)."""
    from . import camera, envmap
    from . import io as fio

    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a dataset folder (no such folder)")
    scene_path = root / SCENE
    if not scene_path.is_file():
        raise DatasetError(f"{root}: not a dataset folder (no {SCENE})")
    try:
        scene = json.loads(scene_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{scene_path}: not valid JSON: {err}") from None
    where = str(scene_path)
    if not isinstance(scene, dict):
        _fail(where, "expected a JSON object at the top")
    if scene.get("format") != FORMAT:
        _fail(f"{where}: format", f"expected {FORMAT!r}, got {scene.get('format')!r}")
    if scene.get("version") != VERSION:
        _fail(f"{where}: version", f"expected {VERSION}, got {scene.get('version')!r}")
    shader = scene.get("shader", "coated")
    if shader not in _SHADERS:
        _fail(f"{where}: shader", f"expected one of {list(_SHADERS)}, got {shader!r}")
    k = scene.get("supersample", 1)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        _fail(f"{where}: supersample", f"expected a positive integer, got {k!r}")

    env = _get(scene, "environment", f"{where}:", dict)
    ew = f"{where}: environment"
    env_file = _file(root, _get(env, "file", ew), f"{ew}.file")
    try:
        m = fio.read_envmap(env_file, env.get("layout"), convention=env.get("convention"))
    except (ValueError, OSError) as err:
        raise DatasetError(f"{ew}.file: cannot read {env_file.name}: {err}") from None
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
    options = {key: env[key] for key in ("irradiance", "bands", "specular") if key in env}

    mesh = _read_mesh(root, _get(scene, "mesh", f"{where}:"), f"{where}: mesh")
    views = _get(scene, "views", f"{where}:", list)
    if not views:
        _fail(f"{where}: views", "expected at least one view")
    images, cameras, masks = [], [], []
    for i, v in enumerate(views):
        vw = f"{where}: views[{i}]"
        image_path = _file(root, _get(v, "image", vw), f"{vw}.image")
        image = _read_image(image_path, f"{vw}.image")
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
            mask_path = _file(root, v["mask"], f"{vw}.mask")
            mask = _read_image(mask_path, f"{vw}.mask")[..., 0] > 0.5
            if mask.shape != image.shape[:2]:
                _fail(
                    f"{vw}.mask",
                    f"{mask_path.name} is {list(mask.shape)}; the image is {list(image.shape[:2])}",
                )
        images.append(image)
        cameras.append(cam)
        masks.append(mask)
    truth = guess = None
    if scene.get("truth") is not None:
        truth = material_from_json(scene["truth"], f"{where}: truth")
    if scene.get("guess") is not None:
        guess = material_from_json(scene["guess"], f"{where}: guess")
    return Dataset(root, scene, images, cameras, masks, mesh, m, options, shader, k, truth, guess)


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
