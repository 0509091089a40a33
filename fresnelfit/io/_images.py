"""Any image file fresnelfit reads or writes (OpenEXR, Radiance .hdr, PNG previews), by its
content: read with the attributes fresnelfit stores, written to a temporary name."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ._common import NegativeRadianceWarning, _check_rotation
from ._open import open_regular
from .openexr import _EXR_MAGIC, _openexr, _read_exr_stream, write_exr
from .radiance import _HDR_EXTENSIONS, _read_hdr_stream, write_hdr

# ---- any image file -------------------------------------------------------------------------


def _file_kind(f: BinaryIO, path: Path) -> str:
    magic = f.read(4)
    f.seek(0)
    if magic == _EXR_MAGIC:
        return "exr"
    if magic[:2] == b"#?":
        return "hdr"
    raise ValueError(
        f"{path}: not an OpenEXR or Radiance HDR file (unrecognised first bytes {magic!r})"
    )


# fresnelfit's own string attributes (OpenEXR header attributes or .hdr header lines).
# ``fresnelfit_convention``: the grid convention of the lat-long map that was written.
_STRING_ATTRS = ("fresnelfit_layout", "fresnelfit_face", "fresnelfit_half", "fresnelfit_convention")


def _read_any(path: Path, channels, open_file=open_regular) -> tuple[np.ndarray, dict, dict]:
    """``(image, attrs, raw header)``; attrs: fresnelfit/OpenEXR envmap attributes found.  The
    file is read from the one binary file ``open_file(path)`` gives (and closed)."""
    with open_file(path) as f:
        kind = _file_kind(f, path)
        if kind == "hdr" and channels is not None:
            raise ValueError(f"{path}: channels=... applies to OpenEXR files only")
        if kind == "exr":
            image, header = _read_exr_stream(f, path, channels)
        else:
            image, header = _read_hdr_stream(f, path)
    attrs: dict[str, Any] = {}
    if kind == "exr":
        exr = _openexr()
        env = header.get("envmap")
        if env is not None:
            attrs["envmap"] = (
                "latlong"
                if env == exr.ENVMAP_LATLONG
                else "cube"
                if env == exr.ENVMAP_CUBE
                else str(env)
            )
        for key in _STRING_ATTRS:
            if isinstance(header.get(key), str):
                attrs[key] = header[key]
        rot = header.get("fresnelfit_rotation")
        if rot is not None:
            attrs["fresnelfit_rotation"] = _file_rotation(path, rot)
        return image, attrs, header
    for key in _STRING_ATTRS:
        if key in header:
            attrs[key] = header[key]
    if "fresnelfit_rotation" in header:
        attrs["fresnelfit_rotation"] = _file_rotation(path, header["fresnelfit_rotation"].split())
    if header.get("fresnelfit_channels") == "1":
        # A one-channel map, stored as grey RGB (equal channels): give back its one channel.
        image = np.ascontiguousarray(image[..., :1])
    return image, attrs, header


def _file_rotation(path: Path, value) -> np.ndarray:
    """The ``fresnelfit_rotation`` attribute of a file as a checked 3x3 rotation."""
    try:
        r = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{path}: bad fresnelfit_rotation attribute {value!r}") from None
    if r.size != 9:
        raise ValueError(f"{path}: bad fresnelfit_rotation attribute: {r.size} numbers, not 9")
    try:
        return _check_rotation(r.reshape(3, 3), "rotation")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad fresnelfit_rotation attribute: {e}") from None


def _write_any(tmp_target: Path, final: Path, image, attrs: dict, opts: dict) -> None:
    """Write one image file (to ``tmp_target``; ``final`` names it in messages)."""
    suffix = final.suffix.lower()
    if suffix in _HDR_EXTENSIONS:
        if "envmap" in attrs:
            raise ValueError(f"cannot write {final}: OpenEXR's envmap layouts need an .exr file")
        hdr = {k: v for k, v in attrs.items() if k != "fresnelfit_rotation"}
        if "fresnelfit_rotation" in attrs:
            hdr["fresnelfit_rotation"] = " ".join(
                f"{v:.9g}" for v in np.asarray(attrs["fresnelfit_rotation"]).ravel()
            )
        if image.shape[-1] not in (1, 3):
            raise ValueError(
                f"cannot write {final}: .hdr stores 1 or 3 channels; the map has "
                f"{image.shape[-1]} (use an .exr file)"
            )
        if image.shape[-1] == 1:
            hdr["fresnelfit_channels"] = "1"  # read_envmap returns one channel again
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NegativeRadianceWarning)
            negative = (np.asarray(image) < 0).any()
            write_hdr(tmp_target, image, header=hdr)
        if negative:
            warnings.warn(
                f"{final}: negative values clamped to 0 (RGBE cannot store them)",
                NegativeRadianceWarning,
                stacklevel=4,
            )
        return
    if suffix != ".exr":
        raise ValueError(
            f"cannot write {final}: unknown file type {final.suffix!r} (use .exr or .hdr)"
        )
    exr = _openexr()
    header = {k: v for k, v in attrs.items() if k != "envmap"}
    if "fresnelfit_rotation" in header:
        header["fresnelfit_rotation"] = np.asarray(header["fresnelfit_rotation"], np.float32)
    if "envmap" in attrs:
        header["envmap"] = exr.ENVMAP_LATLONG if attrs["envmap"] == "latlong" else exr.ENVMAP_CUBE
    write_exr(tmp_target, image, header=header, **opts)
