"""The fields of a dataset's ``scene.json`` (:mod:`fresnelfit.io.dataset`): numbers, matrices,
materials and environment options read and checked, each error naming its field."""

from __future__ import annotations

import math

import numpy as np

from .. import fresnel, lighting, shading

#: The deepest nesting of lists and objects scene.json may have (a valid one has 5: the rows of
#: a view's matrix); deeper ones are refused before Python's recursion limit is near.
_MAX_DEPTH = 32


class DatasetError(ValueError):
    """A dataset that cannot be read: the message names the file and the field."""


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


#: The Fresnel models a dataset may hold (by their names in :data:`fresnelfit.fresnel.MODELS`).
MODELS = ("dielectric", "schlick", "conductor")


def material_from_json(d: dict, where: str = "material"):
    """A :class:`~fresnelfit.shading.Material` from its ``scene.json`` form (the dataset
    format's docstring); :class:`DatasetError` names ``where`` and the field for a bad one."""
    kd = _numbers(_get(d, "kd", where), f"{where}.kd", lo=0.0)
    ks = _numbers(d.get("ks", 1.0), f"{where}.ks", lo=0.0)
    exponent = d.get("exponent")
    if exponent is not None:
        exponent = _number(exponent, f"{where}.exponent", lo=0.0, lo_open=True)
    fd = _get(d, "fresnel", where, dict)
    model = _get(fd, "model", f"{where}.fresnel", str)
    if model not in MODELS:
        _fail(f"{where}.fresnel.model", f"expected one of {list(MODELS)}, got {model!r}")
    cls = fresnel.MODELS[model]
    unknown = sorted(set(fd) - {"model", *cls.parameters})
    if unknown:
        _fail(
            f"{where}.fresnel",
            f"a {model} model takes {list(cls.parameters)}; got {unknown} (a conductor's real "
            "index is ior: eta is the relative IOR everywhere in fresnelfit)"
            if "eta" in unknown and model == "conductor"
            else f"a {model} model takes {list(cls.parameters)}; got {unknown}",
        )
    values = {}
    for name in cls.parameters:
        field = f"{where}.fresnel.{name}"
        if name == "ior_outside":
            values[name] = _numbers(fd.get(name, 1.0), field, lo=0.0, lo_open=True)
        else:
            values[name] = _numbers(_get(fd, name, f"{where}.fresnel"), field, lo=0.0, lo_open=True)
    if model == "schlick" and np.any(np.asarray(values["r0"]) >= 1):
        _fail(f"{where}.fresnel.r0", f"expected values in (0, 1), got {fd['r0']!r}")
    try:
        return shading.Material(kd, ks, exponent, cls(**values))
    except (ValueError, TypeError) as err:
        raise DatasetError(f"{where}: {err}") from None


def material_to_json(material) -> dict:
    """The ``scene.json`` form of a Material with a Dielectric, Schlick or Conductor model."""

    def num(x):
        a = np.asarray(x, np.float64)
        return float(a) if a.ndim == 0 else [float(v) for v in a.ravel()]

    f = material.fresnel
    if f.name not in MODELS:
        raise TypeError(
            "a dataset material's fresnel must be a Dielectric, Schlick or Conductor; got "
            f"{type(f).__name__}"
        )
    fd = {"model": f.name, **{p: num(v) for p, v in zip(f.parameters, f.values(), strict=True)}}
    exponent = None if material.exponent is None else float(material.exponent)
    return {"kd": num(material.kd), "ks": num(material.ks), "exponent": exponent, "fresnel": fd}


def _environment_options(env: dict, where: str) -> dict:
    """The ``irradiance``, ``bands`` and ``specular`` options of the environment object
    (names of :data:`fresnelfit.lighting.IRRADIANCE` and :data:`~fresnelfit.lighting.SPECULAR`),
    checked here so that a bad one names scene.json (not a later Environment)."""
    options = {key: env[key] for key in ("irradiance", "bands", "specular") if key in env}
    for key, allowed in (("irradiance", lighting.IRRADIANCE), ("specular", lighting.SPECULAR)):
        if key in options and options[key] not in allowed:
            _fail(f"{where}.{key}", f"expected one of {list(allowed)}, got {options[key]!r}")
    bands = options.get("bands", 2)
    top = lighting.MAX_BANDS
    if isinstance(bands, bool) or not isinstance(bands, int) or not 0 <= bands <= top:
        _fail(f"{where}.bands", f"expected an integer from 0 to {top}, got {bands!r}")
    return options


def strategies(options: dict) -> dict:
    """The :class:`~fresnelfit.lighting.Environment` strategies of a dataset's environment
    options: ``{"irradiance": ..., "specular": ...}``."""
    irradiance = options.get("irradiance", "sh")
    bands = options.get("bands", 2)
    return {
        "irradiance": lighting.SHIrradiance(bands)
        if irradiance == "sh"
        else lighting.IRRADIANCE[irradiance](),
        "specular": lighting.SPECULAR[options.get("specular", "exact")](),
    }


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
