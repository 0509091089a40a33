"""File I/O: OpenEXR and Radiance ``.hdr`` images, environment-map layouts, PNG previews.

Images are ``[rows, columns, channels]`` float32 arrays, row 0 at the top of the file (the row
viewers show first). Every writer writes to a temporary name beside the target and renames it
(:func:`fresnelfit._files.atomic_path`), so a failed write leaves nothing behind and never
clobbers an existing file; a symbolic link is written through (its target is replaced, the link
stays), an existing file keeps its permission bits, and a read-only file is not replaced.  The
files of a multi-file layout are written all or nothing.  Readers check a header's size claim
against the file and the machine's memory before allocating (``ValueError``, or
:class:`fresnelfit._validate.RequestTooLargeError`, naming the file).

**Environment-map layouts** (``layout=`` of :func:`read_envmap` / :func:`write_envmap`):

=================== ======= =================================================================
layout              map     file(s)
=================== ======= =================================================================
``latlong``         LatLong one ``2N x N`` image in fresnelfit's convention (half-texel centres)
``openexr_latlong`` LatLong one ``2N x N`` image in OpenEXR's convention (``envmap`` attribute
                            ``ENVMAP_LATLONG``: pixel centres on the poles and the seam)
``cube_strip``      CubeMap ``N x 6N``: the GL faces +X, -X, +Y, -Y, +Z, -Z top to bottom, unflipped
``cube_vcross``     CubeMap ``3N x 4N`` vertical cross (see :data:`CROSS_CELLS`)
``cube_hcross``     CubeMap ``4N x 3N`` horizontal cross
``cube_faces``      CubeMap six ``N x N`` files; the path holds ``{face}`` -> px nx py ny pz nz
``openexr_cube``    CubeMap ``N x 6N`` in OpenEXR's convention (``envmap`` = ``ENVMAP_CUBE``)
``dual_paraboloid`` DualPar two ``N x N`` files; the path holds ``{half}`` -> front, back
``sphere``          Sphere  one ``N x N`` image
``hemisphere``      Hemisph one ``N x N`` image
=================== ======= =================================================================

Layouts without the ``openexr_`` prefix store the map's arrays exactly as fresnelfit holds them
(a float32 round trip is bit-exact) and record the layout in a ``fresnelfit_layout`` header
attribute. The ``openexr_`` layouts follow OpenEXR's ``ImfEnvmap`` definitions; reading and
writing them resamples (linear interpolation), so the same probe stored as OpenEXR lat-long and
OpenEXR cube reads into the same radiance field.

**OpenEXR's conventions, and the conversion** (from ``ImfEnvmap.h``/``ImfEnvmap.cpp``):

* Lat-long: column ``x`` has longitude ``-2 pi (x / (W - 1) - 1/2)`` and row ``y`` latitude
  ``-pi (y / (H - 1) - 1/2)``; direction ``(sin lon cos lat, sin lat, cos lon cos lat)``.  In
  fresnelfit's terms that is ``u = x / (W - 1)``, ``v = y / (H - 1)``: the same orientation as
  :class:`~fresnelfit.envmap.LatLong`, with pixel centres on the poles and on the seam instead of
  at half-texel offsets.
* Cube: faces stacked top to bottom +X, -X, +Y, -Y, +Z, -Z, each ``N x N`` with pixel centres on
  the face edges (position ``k / (N - 1)``).  ``faceAndPixelPosition`` and ``pixelPosition`` give,
  with ``(a, b)`` the (column, row) position in a face as a fraction of ``N - 1`` and ``(s, t)``
  the GL face coordinates: ``a = 1 - s, b = t`` on the +X, -X, +Z and -Z faces and ``a = s,
  b = 1 - t`` on +Y and -Y.  OpenEXR's faces are GL's mirrored left-right (side faces) or
  top-bottom (+Y, -Y).
"""

from __future__ import annotations

import math
import numbers
import os
import re
import struct
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._files import atomic_path, transaction
from ._validate import check_memory, is_traced

__all__ = [
    "CROSS_CELLS",
    "FACE_FILE_NAMES",
    "LAYOUTS",
    "EnvmapArrays",
    "EnvmapIOWarning",
    "LayoutWarning",
    "NegativeRadianceWarning",
    "NonFinitePixelsWarning",
    "cube_from_cross",
    "cube_from_openexr",
    "cube_from_strip",
    "cube_to_cross",
    "cube_to_openexr",
    "cube_to_strip",
    "latlong_from_openexr",
    "latlong_to_openexr",
    "read_envmap",
    "read_envmap_arrays",
    "read_exr",
    "read_hdr",
    "write_envmap",
    "write_envmap_arrays",
    "write_exr",
    "write_hdr",
    "write_preview",
]


# ---- warnings -------------------------------------------------------------------------------


class EnvmapIOWarning(UserWarning):
    """Base class of the warnings :mod:`fresnelfit.io` issues."""


class NegativeRadianceWarning(EnvmapIOWarning):
    """A map read from a file holds negative values (kept as they are)."""


class NonFinitePixelsWarning(EnvmapIOWarning):
    """NaN or Inf pixels were replaced with 0 (``nonfinite="clean"``)."""


class LayoutWarning(EnvmapIOWarning):
    """An explicit ``layout`` contradicts what the file's header declares."""


# ---- layouts --------------------------------------------------------------------------------

#: Layout name -> the map kind it stores (a name of :data:`fresnelfit.envmap.KINDS`).
LAYOUTS: dict[str, str] = {
    "latlong": "latlong",
    "openexr_latlong": "latlong",
    "cube_strip": "cube",
    "cube_vcross": "cube",
    "cube_hcross": "cube",
    "cube_faces": "cube",
    "openexr_cube": "cube",
    "dual_paraboloid": "dual_paraboloid",
    "sphere": "sphere",
    "hemisphere": "hemisphere",
}

_DEFAULT_LAYOUT = {
    "latlong": "latlong",
    "cube": "cube_strip",
    "dual_paraboloid": "dual_paraboloid",
    "sphere": "sphere",
    "hemisphere": "hemisphere",
}

_LAYERS = {"latlong": 1, "cube": 6, "dual_paraboloid": 2, "sphere": 1, "hemisphere": 1}

#: File-name parts of the six faces for ``layout="cube_faces"`` (GL order).
FACE_FILE_NAMES = ("px", "nx", "py", "ny", "pz", "nz")
_FACE_LABELS = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
_HALVES = ("front", "back")

#: Cross layouts: face index (GL order) -> (cell row, cell column, rotated by 180 degrees).
#: Faces are fresnelfit's (GL) faces, unflipped, so every edge shared in the cross is an edge
#: of the cube: e.g. -X's right column meets +Z's left column, +Y's bottom row meets +Z's top
#: row.  In the vertical cross -Z hangs below -Y and is turned 180 degrees so that its edge
#: meets -Y's bottom row.
CROSS_CELLS: dict[str, dict[int, tuple[int, int, bool]]] = {
    "vertical": {
        2: (0, 1, False),
        1: (1, 0, False),
        4: (1, 1, False),
        0: (1, 2, False),
        3: (2, 1, False),
        5: (3, 1, True),
    },
    "horizontal": {
        2: (0, 1, False),
        1: (1, 0, False),
        4: (1, 1, False),
        0: (1, 2, False),
        5: (1, 3, False),
        3: (2, 1, False),
    },
}
_CROSS_GRID = {"vertical": (4, 3), "horizontal": (3, 4)}  # cells (rows, columns)


class EnvmapArrays(NamedTuple):
    """An environment map as plain arrays, in fresnelfit's conventions.

    ``kind``: a map kind ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere");
    ``layers``: float32 ``[L, H, W, C]`` (1 layer, 6 cube faces in GL order, or the front and
    back paraboloid halves); ``rotation``: the map-to-world 3x3 rotation stored in the file, or
    ``None``; ``layout``: the file layout it was read from.
    """

    kind: str
    layers: np.ndarray
    rotation: np.ndarray | None
    layout: str


# ---- argument checks ------------------------------------------------------------------------


def _as_path(path, name: str = "path") -> Path:
    if isinstance(path, bytes) or not isinstance(path, str | os.PathLike):
        raise TypeError(f"{name} must be a str or os.PathLike; got {type(path).__name__}")
    p = Path(path)
    if not str(p) or str(p) == ".":
        raise ValueError(f"{name} must name a file; got {str(path)!r}")
    if "\0" in str(p):
        raise ValueError(f"{name} must not contain a NUL character; got {str(path)!r}")
    return p


def _as_float_image(image, name: str, *, ndim: tuple[int, ...] = (3,)) -> np.ndarray:
    if is_traced(image):
        raise TypeError(
            f"{name} must be a concrete array; files cannot be read or written inside jit, vmap "
            "or grad"
        )
    try:
        a = np.asarray(image)
    except (TypeError, ValueError) as e:
        raise TypeError(
            f"{name} must be an array of real numbers; got {type(image).__name__} ({e})"
        ) from None
    if a.dtype == object or not (
        np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    ):
        raise TypeError(f"{name} must be an array of real numbers; got dtype {a.dtype}")
    if a.ndim not in ndim:
        want = " or ".join(f"{n}-D" for n in ndim)
        raise ValueError(f"{name} must be {want} (channels last); got shape {a.shape}")
    if a.size == 0:
        raise ValueError(f"{name} must not be empty; got shape {a.shape}")
    return a


def _check_choice(value, name: str, choices) -> None:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)}; got {value!r}")


def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def _check_real(x, name: str) -> float:
    """A finite real number (Python or NumPy scalar, not bool)."""
    if isinstance(x, bool | np.bool_) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a real number; got {x!r}")
    if not math.isfinite(float(x)):
        raise ValueError(f"{name} must be finite; got {x!r}")
    return float(x)


def _check_rotation(rotation, where: str = "rotation") -> np.ndarray:
    """A proper 3x3 rotation as float32, checked as fresnelfit.envmap's maps check theirs
    (orthonormal to 1e-4, determinant +1), so every rotation written reads back."""
    try:
        r = np.asarray(rotation, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{where} must be a 3x3 matrix of real numbers; got {rotation!r}") from None
    if r.shape != (3, 3):
        raise ValueError(f"{where} must be a 3x3 matrix; got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"{where} must be finite; got {r.tolist()}")
    err = float(np.max(np.abs(r @ r.T - np.eye(3))))
    if err > 1e-4 or np.linalg.det(r) < 0:
        raise ValueError(
            f"{where} must be a proper rotation matrix (orthonormal, determinant +1); got "
            f"|R R^T - I| = {err:.2g}, det = {np.linalg.det(r):.3g}"
        )
    return r.astype(np.float32)


def _check_layout(layout) -> None:
    if layout is not None and (not isinstance(layout, str) or layout not in LAYOUTS):
        raise ValueError(f"layout must be None or one of {sorted(LAYOUTS)}; got {layout!r}")


# ---- OpenEXR --------------------------------------------------------------------------------

_EXR_MAGIC = b"\x76\x2f\x31\x01"
_HALF_MAX = 65504.0
# Scanlines per chunk of each compression, by its id in the file (OpenEXR's ImfCompression.h).
_LINES_PER_CHUNK = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
# Channel names that hold no pixel data of their own in our sense are not special; these are
# only the default orders.
_DEFAULT_CHANNELS = {1: ("Y",), 2: ("Y", "A"), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}
# Header attributes that describe the pixel data and are set by write_exr itself.
_STRUCTURAL = frozenset(
    {
        "channels",
        "chunkCount",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "name",
        "preview",
        "tiles",
        "type",
        "version",
    }
)


def _openexr():
    import OpenEXR

    return OpenEXR


def _compressions() -> dict[str, Any]:
    out = {}
    for name, value in _openexr().Compression.__members__.items():
        if name.startswith("NUM_"):
            continue
        key = name.lower().removesuffix("_compression")
        out["none" if key == "no" else key] = value
    return out


def _read_cstring(f, path: Path, limit: int = 256) -> bytes:
    out = bytearray()
    while True:
        c = f.read(1)
        if not c:
            raise ValueError(f"{path}: truncated OpenEXR file (the header is cut short)")
        if c == b"\0":
            return bytes(out)
        out += c
        if len(out) > limit:
            raise ValueError(f"{path}: not a valid OpenEXR file (attribute name too long)")


def _check_exr_structure(path: Path) -> None:
    """Raise ``ValueError`` if ``path`` is not an OpenEXR file or is cut short.

    The OpenEXR library reads a cut file without an error when the missing bytes hold only
    chunks it does not decode (smaller mip levels), or prints a warning and returns no data;
    this check parses the header and the chunk offset table and makes sure the last chunk
    lies within the file.  Multi-part and deep files are left to the library.
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(4) != _EXR_MAGIC:
            raise ValueError(f"{path}: not an OpenEXR file (wrong magic number)")
        head = f.read(4)
        if len(head) < 4:
            raise ValueError(f"{path}: truncated OpenEXR file (the header is cut short)")
        version = struct.unpack("<i", head)[0]
        if version & 0x1800:  # multi-part or deep ("non-image") files
            return
        tiled_flag = bool(version & 0x200)
        attrs: dict[str, bytes] = {}
        while True:
            name = _read_cstring(f, path)
            if not name:
                break
            _read_cstring(f, path)  # the type name
            raw = f.read(4)
            if len(raw) < 4:
                raise ValueError(f"{path}: truncated OpenEXR file (the header is cut short)")
            n = struct.unpack("<i", raw)[0]
            if n < 0:
                raise ValueError(f"{path}: not a valid OpenEXR file (negative attribute size)")
            value = f.read(n) if n <= size - f.tell() else b""
            if len(value) < n:
                raise ValueError(f"{path}: truncated OpenEXR file (the header is cut short)")
            attrs[name.decode("latin-1")] = value
        table_start = f.tell()
        count = _exr_chunk_count(attrs, tiled_flag)
        if count is not None and count < 0:
            raise ValueError(f"{path}: not a valid OpenEXR file (negative chunk count {count})")
        if count is not None and 8 * count > size - table_start:  # never allocate the claim
            raise ValueError(
                f"{path}: truncated or corrupt OpenEXR file (the header's image needs a chunk "
                f"offset table of {8 * count} bytes at offset {table_start}; the file has {size} "
                "bytes)"
            )
        _check_exr_memory(path, attrs)
        if count is None:
            return
        table = f.read(8 * count)
        if len(table) < 8 * count:
            raise ValueError(
                f"{path}: truncated OpenEXR file (the chunk offset table needs {8 * count} bytes "
                f"at offset {table_start}; the file has {size} bytes)"
            )
        offsets = np.frombuffer(table, dtype="<u8")
        bad = (offsets < table_start + 8 * count) | (offsets >= size)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(
                f"{path}: truncated or incomplete OpenEXR file ({int(bad.sum())} of {count} "
                f"chunks lie outside the file, the first is chunk {k} at offset {int(offsets[k])}; "
                f"the file has {size} bytes)"
            )
        last = int(offsets.max())
        f.seek(last)
        chunk_head = 20 if tiled_flag else 8
        raw = f.read(chunk_head)
        if len(raw) < chunk_head:
            raise ValueError(f"{path}: truncated OpenEXR file (the last chunk is cut short)")
        data_size = struct.unpack("<i", raw[-4:])[0]
        if data_size < 0 or last + chunk_head + data_size > size:
            raise ValueError(
                f"{path}: truncated OpenEXR file (the last chunk, at offset {last}, needs "
                f"{chunk_head + data_size} bytes; the file ends after {size - last})"
            )


# Bytes per sample of OpenEXR's pixel types (UINT, HALF, FLOAT).
_EXR_TYPE_BYTES = {0: 4, 1: 2, 2: 4}


def _exr_channel_bytes(chlist: bytes) -> list[int] | None:
    """Bytes per pixel of each channel of a ``chlist`` attribute, or None if it is malformed."""
    out, pos = [], 0
    while pos < len(chlist) and chlist[pos] != 0:
        end = chlist.find(b"\0", pos)
        if end < 0 or end + 17 > len(chlist):
            return None
        ptype, _, _, xs, ys = struct.unpack("<iB3sii", chlist[end + 1 : end + 17])
        if ptype not in _EXR_TYPE_BYTES or xs < 1 or ys < 1:
            return None
        out.append(_EXR_TYPE_BYTES[ptype])
        pos = end + 17
    return out


def _check_exr_memory(path: Path, attrs: dict[str, bytes]) -> None:
    """Refuse, before the OpenEXR library allocates it, an image too large for this machine.

    The library holds every channel at its own type; read_exr copies them (np.array) and then
    builds the float32 ``[H, W, C]`` image from float32 copies of the channels it returns.
    """
    dw = attrs.get("dataWindow")
    if dw is None or len(dw) != 16:
        return
    x0, y0, x1, y1 = struct.unpack("<4i", dw)
    w, h = x1 - x0 + 1, y1 - y0 + 1
    if w < 1 or h < 1:
        raise ValueError(f"{path}: not a valid OpenEXR file (empty data window {w} x {h})")
    sizes = _exr_channel_bytes(attrs.get("channels", b"")) or [4]
    per_pixel = 2 * sum(sizes) + 8 * len(sizes)
    check_memory(
        w * h * per_pixel,
        f"{path}: reading its {w} x {h} image ({len(sizes)} channels)",
        hint="the file's header may be corrupt",
    )


def _exr_chunk_count(attrs: dict[str, bytes], tiled: bool) -> int | None:
    """The number of chunks of a single-part image from its header, or None if unknown."""
    if "chunkCount" in attrs and len(attrs["chunkCount"]) == 4:
        return struct.unpack("<i", attrs["chunkCount"])[0]
    dw = attrs.get("dataWindow")
    if dw is None or len(dw) != 16:
        return None
    x0, y0, x1, y1 = struct.unpack("<4i", dw)
    w, h = x1 - x0 + 1, y1 - y0 + 1
    if w < 1 or h < 1:
        return None
    if not tiled:
        comp = attrs.get("compression")
        lines = _LINES_PER_CHUNK.get(comp[0]) if comp else None
        return None if lines is None else -(-h // lines)
    td = attrs.get("tiles")
    if td is None or len(td) != 9:
        return None
    tx, ty, mode = struct.unpack("<IIB", td)
    level_mode, round_up = mode & 0xF, bool(mode >> 4)
    if tx < 1 or ty < 1:
        return None

    def log2(n: int) -> int:
        k = n.bit_length() - 1  # floor
        return k + 1 if round_up and (1 << k) < n else k

    def level_size(n: int, level: int) -> int:
        s = n >> level
        if round_up and (s << level) < n:
            s += 1
        return max(s, 1)

    def tiles(lw: int, lh: int) -> int:
        return -(-lw // tx) * -(-lh // ty)

    if level_mode == 0:
        return tiles(w, h)
    if level_mode == 1:
        n = log2(max(w, h)) + 1
        return sum(tiles(level_size(w, k), level_size(h, k)) for k in range(n))
    if level_mode == 2:
        nx, ny = log2(w) + 1, log2(h) + 1
        return sum(tiles(level_size(w, i), level_size(h, j)) for i in range(nx) for j in range(ny))
    return None


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise ValueError(f"{path}: not a file")


def _default_channel_order(names: Sequence[str]) -> list[str]:
    present = set(names)
    first: list[str] = []
    if {"R", "G", "B"} <= present:
        first = ["R", "G", "B"] + (["A"] if "A" in present else [])
    elif "Y" in present:
        first = ["Y"] + (["A"] if "A" in present else [])
    return first + sorted(present - set(first))


def _channel_request(channels, path: Path, available: Sequence[str]) -> list[str]:
    if channels is None:
        return _default_channel_order(available)
    if isinstance(channels, str):
        if channels in available:
            names = [channels]
        elif all(c in available for c in channels):
            names = list(channels)  # "RGB" -> R, G, B
        else:
            names = [channels]
    elif isinstance(channels, Sequence) and all(isinstance(c, str) for c in channels):
        names = list(channels)
    else:
        raise TypeError(f"channels must be None, a str or a sequence of str; got {channels!r}")
    if not names:
        raise ValueError("channels must name at least one channel")
    missing = [c for c in names if c not in available]
    if missing:
        raise ValueError(
            f"{path}: no channel(s) {missing}; the file has {sorted(available)} "
            "(pass channels=... to choose)"
        )
    return names


def read_exr(path, *, channels=None) -> tuple[np.ndarray, dict]:
    """Read an OpenEXR image: ``(image float32 [H, W, C], header dict)``.

    ``channels`` picks channels by name and order (a sequence of names, or a string such as
    ``"RGB"`` or ``"Y"``); by default R, G, B (and A) when present, else Y (and A), followed
    by any other channels in alphabetical order.  float16 and float32 (and uint) channels are
    returned as float32 (float16 exactly).  Scanline and tiled files are read; for mip- and
    rip-mapped files, level 0.  The header is OpenEXR's, as the ``OpenEXR`` package gives it.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is not
    OpenEXR, is truncated, lacks a requested channel, or whose header claims an image larger
    than the file could hold or than memory can (single-part files; checked before the OpenEXR
    library allocates it).
    """
    path = _as_path(path)
    _check_readable(path)
    _check_exr_structure(path)
    exr = _openexr()
    try:
        with exr.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            arrays = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"{path}: OpenEXR could not read the file: {e}") from e
    if not arrays:
        raise ValueError(f"{path}: the OpenEXR file holds no image channels")
    names = _channel_request(channels, path, list(arrays))
    shapes = {arrays[n].shape for n in names}
    if len(shapes) != 1:
        raise ValueError(
            f"{path}: channels {names} have different sizes {sorted(shapes)} (subsampled "
            "channels are not supported)"
        )
    image = np.stack([arrays[n].astype(np.float32) for n in names], axis=-1)
    return image, header


def _float_dtype(dtype) -> np.dtype:
    if isinstance(dtype, str) and dtype in ("float32", "float16"):
        return np.dtype(dtype)
    if dtype in (np.float32, np.float16):
        return np.dtype(dtype)
    raise ValueError(f"dtype must be 'float32' or 'float16'; got {dtype!r}")


def _compression(value):
    table = _compressions()
    if isinstance(value, str) and value.lower() in table:
        return table[value.lower()]
    if isinstance(value, _openexr().Compression):
        return value
    raise ValueError(
        f"compression must be one of {sorted(table)} (or an OpenEXR.Compression); got {value!r}"
    )


def _tile_size(tiled, tile_size) -> tuple[int, int] | None:
    if not isinstance(tiled, bool):
        raise TypeError(f"tiled must be True or False; got {tiled!r}")
    ts = (tile_size, tile_size) if _is_int(tile_size) else tile_size
    if (
        not isinstance(ts, tuple | list)
        or len(ts) != 2
        or not all(_is_int(t) and 1 <= t <= 2**31 - 1 for t in ts)
    ):
        raise ValueError(f"tile_size must be a positive int or (x, y) pair; got {tile_size!r}")
    if not tiled:
        return None
    return int(ts[0]), int(ts[1])


def write_exr(
    path,
    image,
    *,
    dtype="float32",
    tiled: bool = False,
    tile_size: int | tuple[int, int] = 64,
    compression="zip",
    channels: Sequence[str] | None = None,
    header: dict | None = None,
) -> Path:
    """Write ``image`` (``[H, W, C]`` or ``[H, W]``) as a single-part OpenEXR file.

    ``dtype``: "float32" or "float16" (float16 rejects finite values beyond its range).
    ``tiled``: scanline (False) or tiled (True, one level, tiles of ``tile_size``).
    ``compression``: "zip" (default), "none", "rle", "zips", "piz" (all lossless: the round
    trip through :func:`read_exr` is bit-exact), or the lossy "pxr24", "b44", "b44a", "dwaa",
    "dwab" (and any other name of ``OpenEXR.Compression``).  ``channels``: names for the C
    channels (default Y; Y, A; R, G, B; R, G, B, A for 1-4 channels).  ``header``: extra
    attributes (a dict as :func:`read_exr` returns; attributes that describe the pixel data,
    such as ``channels``, ``dataWindow``, ``tiles`` or ``preview``, are replaced).
    """
    path = _as_path(path)
    a = _as_float_image(image, "image", ndim=(2, 3))
    if a.ndim == 2:
        a = a[..., None]
    dt = _float_dtype(dtype)
    comp = _compression(compression)
    tiles = _tile_size(tiled, tile_size)
    nch = a.shape[-1]
    if channels is None:
        if nch not in _DEFAULT_CHANNELS:
            raise ValueError(
                f"image has {nch} channels; pass channels=[...] with {nch} names (defaults "
                "exist for 1-4 channels)"
            )
        names = list(_DEFAULT_CHANNELS[nch])
    else:
        if (
            isinstance(channels, str)
            or not isinstance(channels, Sequence)
            or not all(isinstance(c, str) and c for c in channels)
        ):
            raise TypeError(f"channels must be a sequence of non-empty str; got {channels!r}")
        names = list(channels)
        if len(names) != nch or len(set(names)) != nch:
            raise ValueError(
                f"channels must be {nch} distinct names (one per channel of image); got {names}"
            )
    if header is not None and not (
        isinstance(header, dict) and all(isinstance(k, str) for k in header)
    ):
        raise TypeError("header must be a dict with str keys")
    data = a.astype(np.float64 if a.dtype == np.float64 else np.float32)
    if dt == np.float16:
        big = np.isfinite(data) & (np.abs(data) >= _HALF_MAX + 16)  # rounds to inf in float16
        if big.any():
            idx = tuple(int(i) for i in np.argwhere(big)[0])
            raise ValueError(
                f"image has {int(big.sum())} values beyond float16's range (+-{_HALF_MAX:g}), "
                f"first at (row, column, channel) {idx}: {data[idx]:.6g}; use dtype='float32'"
            )
    with np.errstate(over="ignore", invalid="ignore"):
        data = data.astype(dt)
    exr = _openexr()
    hdr = {k: v for k, v in (header or {}).items() if k not in _STRUCTURAL}
    hdr["compression"] = comp
    if tiles is None:
        hdr["type"] = exr.scanlineimage
    else:
        td = exr.TileDescription()
        td.xSize, td.ySize = tiles
        td.mode = exr.ONE_LEVEL
        hdr["type"] = exr.tiledimage
        hdr["tiles"] = td
    chans = {n: np.ascontiguousarray(data[..., k]) for k, n in enumerate(names)}
    with atomic_path(path) as tmp:
        try:
            with exr.File(hdr, chans) as f:
                f.write(str(tmp))
        except (RuntimeError, TypeError, ValueError) as e:
            raise ValueError(f"cannot write {path}: {e}") from e
    return path


# ---- Radiance .hdr (RGBE) -------------------------------------------------------------------

_HDR_EXTENSIONS = (".hdr", ".pic", ".rgbe")
_RES_RE = re.compile(rb"^([-+])([XY]) +(\d{1,10}) +([-+])([XY]) +(\d{1,10})$")
# Peak memory of read_hdr per pixel: the RGBE bytes (4) and the float32 image (12), plus one more
# float32 image where the orientation needs a copy (12); the conversion goes in bounded chunks.
_HDR_BYTES_PER_PIXEL = 28
_HDR_CHUNK_PIXELS = 1 << 20


def _hdr_min_scanline_bytes(n: int) -> int:
    """The fewest bytes a scanline of ``n`` pixels can take in a valid file (the best case of
    every encoding a reader accepts for it), to check a header's size claim against the file."""
    # Flat, with old-style runs: one pixel, then run markers of 255 << 8k pixels each.
    flat = 4 if n == 1 else 4 + 4 * (((n - 1).bit_length() + 7) // 8)
    if 8 <= n < 0x8000:  # new-style RLE: a 4-byte head, then runs of <= 127 in each channel
        return min(flat, 4 + 4 * 2 * -(-n // 127))
    return flat


def _check_hdr_claim(path: Path, n_major: int, n_minor: int, available: int, shape: str) -> None:
    need = n_major * _hdr_min_scanline_bytes(n_minor)
    if need > available:
        raise ValueError(
            f"{path}: truncated or corrupt Radiance HDR file: the header claims a {shape} image, "
            f"which needs at least {need} bytes of pixel data, but only {available} follow"
        )
    check_memory(
        n_major * n_minor * _HDR_BYTES_PER_PIXEL,
        f"{path}: reading its {shape} image",
        hint="the file's header may be corrupt",
    )


def _rgbe_to_float(rgbe: np.ndarray) -> np.ndarray:
    """``[..., 4]`` uint8 RGBE -> ``[..., 3]`` float32, as Radiance's ``colr_color``.

    ``(m + 1/2) 2^(e - 136)`` for exponent byte ``e > 0``; 0 where ``e == 0``.
    """
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return ((rgbe[..., :3].astype(np.float64) + 0.5) * scale[..., None]).astype(np.float32)


def _float_to_rgbe(rgb: np.ndarray) -> np.ndarray:
    """``[..., 3]`` non-negative finite floats -> ``[..., 4]`` uint8, as Radiance's ``setcolr``."""
    rgb = rgb.astype(np.float64)
    v = rgb.max(axis=-1)
    ok = v > 1e-32
    mant, ex = np.frexp(np.where(ok, v, 1.0))
    scale = np.where(ok, mant * 256.0 / np.where(ok, v, 1.0), 0.0)
    out = np.zeros((*rgb.shape[:-1], 4), np.uint8)
    out[..., :3] = np.clip(np.floor(rgb * scale[..., None]), 0, 255).astype(np.uint8)
    out[..., 3] = np.where(ok, ex + 128, 0).astype(np.uint8)
    return out


def _decode_rle_channel(buf: bytes, pos: int, n: int, path: Path) -> tuple[np.ndarray, int]:
    """One channel of a new-style (adaptive RLE) scanline: ``n`` bytes from ``buf[pos:]``."""
    out = np.empty(n, np.uint8)
    i, end = 0, len(buf)
    while i < n:
        if pos >= end:
            raise ValueError(f"{path}: truncated Radiance HDR file (a scanline is cut short)")
        code = buf[pos]
        pos += 1
        if code > 128:
            run = code - 128
            if i + run > n or pos >= end:
                raise ValueError(f"{path}: corrupt Radiance HDR file (a run overruns a scanline)")
            out[i : i + run] = buf[pos]
            pos += 1
            i += run
        else:
            if code == 0 or i + code > n:
                raise ValueError(f"{path}: corrupt Radiance HDR file (bad literal count)")
            if pos + code > end:
                raise ValueError(f"{path}: truncated Radiance HDR file (a scanline is cut short)")
            out[i : i + code] = np.frombuffer(buf, np.uint8, code, pos)
            pos += code
            i += code
    return out, pos


def _decode_flat(buf: bytes, pos: int, n: int, path: Path) -> tuple[np.ndarray, int]:
    """A flat scanline of ``n`` RGBE pixels, with Radiance's old run markers (1, 1, 1, k)."""
    if pos + 4 * n > len(buf):
        raise ValueError(f"{path}: truncated Radiance HDR file (a scanline is cut short)")
    line = np.frombuffer(buf, np.uint8, 4 * n, pos).reshape(n, 4)
    if not np.any((line[:, 0] == 1) & (line[:, 1] == 1) & (line[:, 2] == 1)):
        return line.copy(), pos + 4 * n
    out = np.empty((n, 4), np.uint8)  # old-style run-length encoding: decode pixel by pixel
    i, shift = 0, 0
    while i < n:
        if pos + 4 > len(buf):
            raise ValueError(f"{path}: truncated Radiance HDR file (a scanline is cut short)")
        px = buf[pos : pos + 4]
        pos += 4
        if px[0] == 1 and px[1] == 1 and px[2] == 1:
            if i == 0:
                raise ValueError(f"{path}: corrupt Radiance HDR file (a run starts a scanline)")
            run = px[3] << shift
            if i + run > n:
                raise ValueError(f"{path}: corrupt Radiance HDR file (a run overruns a scanline)")
            out[i : i + run] = out[i - 1]
            i += run
            shift += 8
        else:
            out[i] = np.frombuffer(px, np.uint8)
            i += 1
            shift = 0
    return out, pos


def read_hdr(path) -> tuple[np.ndarray, dict]:
    """Read a Radiance RGBE (``.hdr``) image: ``(image float32 [H, W, 3], header dict)``.

    Reads run-length encoded (new and old style) and flat scanlines and every orientation of
    the resolution string (``-Y H +X W``, the usual one, is top row first).  Values are
    Radiance's ``(m + 1/2) 2^(e - 136)``, divided by the product of the header's ``EXPOSURE``
    values (which Radiance defines as a multiplier already applied).  The header dict holds
    ``format``, ``exposure``, ``resolution`` and every other ``NAME=value`` line (names
    lower-cased).  A resolution line claiming more pixels than the rest of the file could encode,
    or than memory can hold, is refused (``ValueError`` naming the file) before any allocation.
    """
    path = _as_path(path)
    _check_readable(path)
    buf = path.read_bytes()
    if not buf.startswith(b"#?"):
        raise ValueError(f"{path}: not a Radiance HDR file (it does not start with '#?')")
    pos = buf.find(b"\n")
    if pos < 0:
        raise ValueError(f"{path}: truncated Radiance HDR file (no header)")
    header: dict[str, Any] = {"program": buf[2:pos].decode("latin-1").strip()}
    exposure = 1.0
    pos += 1
    while True:
        nl = buf.find(b"\n", pos)
        if nl < 0:
            raise ValueError(f"{path}: truncated Radiance HDR file (the header does not end)")
        line = buf[pos:nl].strip()
        pos = nl + 1
        if not line:
            break
        if line.startswith(b"#") or b"=" not in line:
            continue
        key, _, value = line.decode("latin-1").partition("=")
        key, value = key.strip().lower(), value.strip()
        if key == "format":
            if value != "32-bit_rle_rgbe":
                raise ValueError(
                    f"{path}: unsupported Radiance format {value!r} (only 32-bit_rle_rgbe)"
                )
        elif key == "exposure":
            try:
                exposure *= float(value)
            except ValueError:
                raise ValueError(f"{path}: bad EXPOSURE value {value!r}") from None
        else:
            header[key] = value
    nl = buf.find(b"\n", pos)
    if nl < 0:
        raise ValueError(f"{path}: truncated Radiance HDR file (no resolution line)")
    m = _RES_RE.match(buf[pos:nl].strip())
    if m is None or m.group(2) == m.group(5):
        raise ValueError(
            f"{path}: bad Radiance resolution line {buf[pos:nl][:40]!r} (expected e.g. "
            "'-Y 512 +X 1024')"
        )
    pos = nl + 1
    n_major, n_minor = int(m.group(3)), int(m.group(6))
    if n_major < 1 or n_minor < 1:
        raise ValueError(f"{path}: bad Radiance image size {n_minor} x {n_major}")
    width, height = (n_major, n_minor) if m.group(2) == b"X" else (n_minor, n_major)
    _check_hdr_claim(path, n_major, n_minor, len(buf) - pos, f"{width} x {height}")
    f32 = np.finfo(np.float32)
    if not (math.isfinite(exposure) and float(f32.tiny) <= exposure <= float(f32.max)):
        raise ValueError(f"{path}: bad EXPOSURE {exposure!r} (must be a positive float32 number)")
    header.update(
        format="32-bit_rle_rgbe", exposure=exposure, resolution=m.group(0).decode("ascii")
    )
    data = np.empty((n_major, n_minor, 4), np.uint8)
    for k in range(n_major):
        head = buf[pos : pos + 4]
        if (
            8 <= n_minor < 0x8000
            and len(head) == 4
            and head[0] == 2
            and head[1] == 2
            and head[2] < 128
        ):
            if (head[2] << 8 | head[3]) != n_minor:
                raise ValueError(
                    f"{path}: corrupt Radiance HDR file (scanline {k} has length "
                    f"{head[2] << 8 | head[3]}, expected {n_minor})"
                )
            pos += 4
            for c in range(4):
                data[k, :, c], pos = _decode_rle_channel(buf, pos, n_minor, path)
        else:
            data[k], pos = _decode_flat(buf, pos, n_minor, path)
    image = np.empty((n_major, n_minor, 3), np.float32)
    rows = max(1, _HDR_CHUNK_PIXELS // n_minor)
    for k in range(0, n_major, rows):
        image[k : k + rows] = _rgbe_to_float(data[k : k + rows])
    del data
    # Radiance's axes: y points up (-Y = top row first), x right; the first pair is the
    # slow (scanline) axis.
    if m.group(2) == b"X":
        image = image.transpose(1, 0, 2)  # -> [y, x]
        y_sign, x_sign = m.group(4), m.group(1)
    else:
        y_sign, x_sign = m.group(1), m.group(4)
    if y_sign == b"+":
        image = image[::-1]
    if x_sign == b"-":
        image = image[:, ::-1]
    image = np.ascontiguousarray(image)
    if exposure != 1.0:
        image /= np.float32(exposure)
    return image, header


def _encode_rle_channel(x: np.ndarray, out: bytearray) -> None:
    """Append Radiance's adaptive run-length encoding of one byte channel of a scanline.

    Runs of 4 or more equal bytes (Radiance's MINRUN) become run codes ``128 + k, value``
    (``k <= 127``); everything between them goes in literal blocks of up to 128 bytes.
    """
    n = len(x)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(x)) + 1])
    lengths = np.diff(np.concatenate([starts, [n]]))
    long = lengths >= 4

    def literals(i: int, j: int) -> None:
        while i < j:
            k = min(128, j - i)
            out.append(k)
            out.extend(x[i : i + k].tobytes())
            i += k

    i = 0
    for s, length in zip(starts[long].tolist(), lengths[long].tolist(), strict=True):
        literals(i, s)
        value = int(x[s])
        i = s + length
        while length > 0:
            k = min(127, length)
            out.extend((128 + k, value))
            length -= k
    literals(i, n)


def write_hdr(path, image, *, rle: bool = True, header: dict | None = None) -> Path:
    """Write ``image`` (``[H, W, 3]``, or ``[H, W]``/``[H, W, 1]`` as grey) as Radiance RGBE.

    Orientation ``-Y H +X W`` (top row first); ``rle=True`` writes new-style run-length
    encoded scanlines (for widths 8 to 32767, else flat), ``rle=False`` flat ones.  RGBE keeps
    about 8 bits of mantissa shared by the three channels: each value comes back within
    ``max(r, g, b) / 256`` (decoding adds half a step, as Radiance does).  Negative values are
    clamped to 0 with a :class:`NegativeRadianceWarning`; NaN or Inf raise ``ValueError``.
    ``header``: extra ``NAME=value`` lines (str keys and values without newlines).
    """
    path = _as_path(path)
    a = _as_float_image(image, "image", ndim=(2, 3))
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    if a.shape[-1] != 3:
        raise ValueError(f"image must have 1 or 3 channels for .hdr; got {a.shape[-1]}")
    if not isinstance(rle, bool):
        raise TypeError(f"rle must be True or False; got {rle!r}")
    if header is not None and not isinstance(header, dict):
        raise TypeError(f"header must be a dict of NAME -> value; got {type(header).__name__}")
    lines = []
    for k, v in (header or {}).items():
        if not isinstance(k, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            raise ValueError(f"header names must be identifiers; got {k!r}")
        if k.lower() in ("format", "exposure", "program", "resolution"):
            continue
        v = str(v)
        if "\n" in v or "\r" in v:
            raise ValueError(f"header value of {k!r} must not contain a newline")
        try:
            v.encode("latin-1")
        except UnicodeEncodeError:
            raise ValueError(
                f"header value of {k!r} must be Latin-1 text (Radiance headers are 8-bit); got "
                f"{v!r}"
            ) from None
        lines.append(f"{k}={v}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"image has {int(bad.sum())} NaN or Inf values (first at (row, column, channel) "
            f"{idx}); Radiance HDR cannot store them"
        )
    if (a < 0).any():
        warnings.warn(
            f"{path}: {int((a < 0).sum())} negative values (minimum {a.min():.6g}) clamped to 0 "
            "(RGBE cannot store them)",
            NegativeRadianceWarning,
            stacklevel=2,
        )
        a = np.maximum(a, 0)
    if (a >= 2.0**127).any():
        raise ValueError(f"image has values >= 2^127, beyond RGBE's range; max {a.max():.6g}")
    h, w = a.shape[:2]
    rgbe = _float_to_rgbe(a)
    out = bytearray(b"#?RADIANCE\n")
    for line in lines:
        out += line.encode("latin-1") + b"\n"
    out += b"FORMAT=32-bit_rle_rgbe\n\n"
    out += f"-Y {h} +X {w}\n".encode("ascii")
    if rle and 8 <= w < 0x8000:
        for k in range(h):
            out += bytes((2, 2, w >> 8, w & 0xFF))
            for c in range(4):
                _encode_rle_channel(rgbe[k, :, c], out)
    else:
        out += rgbe.tobytes()
    with atomic_path(path) as tmp:
        tmp.write_bytes(bytes(out))
    return path


# ---- any image file -------------------------------------------------------------------------


def _file_kind(path: Path) -> str:
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic == _EXR_MAGIC:
        return "exr"
    if magic[:2] == b"#?":
        return "hdr"
    raise ValueError(
        f"{path}: not an OpenEXR or Radiance HDR file (unrecognised first bytes {magic!r})"
    )


def _read_any(path: Path, channels) -> tuple[np.ndarray, dict, dict]:
    """``(image, attrs, raw header)``; attrs: fresnelfit/OpenEXR envmap attributes found."""
    _check_readable(path)
    kind = _file_kind(path)
    attrs: dict[str, Any] = {}
    if kind == "exr":
        image, header = read_exr(path, channels=channels)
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
        for key in ("fresnelfit_layout", "fresnelfit_face", "fresnelfit_half"):
            if isinstance(header.get(key), str):
                attrs[key] = header[key]
        rot = header.get("fresnelfit_rotation")
        if rot is not None:
            attrs["fresnelfit_rotation"] = _file_rotation(path, rot)
        return image, attrs, header
    if channels is not None:
        raise ValueError(f"{path}: channels=... applies to OpenEXR files only")
    image, header = read_hdr(path)
    for key in ("fresnelfit_layout", "fresnelfit_face", "fresnelfit_half"):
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


# ---- array conversions: OpenEXR's conventions <-> fresnelfit's -------------------------------


def _interp_axis(x: np.ndarray, pos: np.ndarray, axis: int, *, period: int | None = None):
    """Linear interpolation of ``x`` along ``axis`` at fractional indices ``pos``.

    Without ``period`` the indices are clamped to ``[0, n - 1]``; with it they wrap.
    """
    n = x.shape[axis]
    pos = np.asarray(pos, dtype=np.float64)
    if period is None:
        pos = np.clip(pos, 0, n - 1)
    i0 = np.floor(pos).astype(np.int64)
    w = pos - i0
    if period is None:
        i0 = np.minimum(i0, n - 2) if n > 1 else np.zeros_like(i0)
        w = pos - i0
        i1 = np.minimum(i0 + 1, n - 1)
    else:
        i0, i1 = i0 % period, (i0 + 1) % period
    shape = [1] * x.ndim
    shape[axis] = len(pos)
    w = w.reshape(shape)
    a = np.take(x, i0, axis=axis).astype(np.float64)
    b = np.take(x, i1, axis=axis).astype(np.float64)
    return a * (1 - w) + b * w


def _openexr_positions(n: int) -> np.ndarray:
    """OpenEXR's pixel positions along an axis of ``n`` pixels as fractions of the axis:
    ``k / (n - 1)``, and ``1/2`` for a single pixel (``ImfEnvmap.cpp``: latitude and longitude
    0, or the face centre, when the data window is one pixel wide)."""
    return np.full(1, 0.5) if n == 1 else np.arange(n) / (n - 1)


def latlong_from_openexr(image) -> np.ndarray:
    """An OpenEXR lat-long image (``ENVMAP_LATLONG``) -> fresnelfit's ``LatLong`` image.

    Same size and orientation; OpenEXR's column ``x`` sits at ``u = x / (W - 1)`` and row ``y``
    at ``v = y / (H - 1)`` (on the seam and the poles; a single row is the equator and a single
    column ``u = 1/2``), fresnelfit's at ``(j + 1/2) / W`` and ``(i + 1/2) / H``: resampled by
    linear interpolation along each axis.  Any ``H x W`` (the usual ``2N x N`` included).
    """
    a = _as_float_image(image, "image")
    h, w = a.shape[:2]
    rows = (np.arange(h) + 0.5) / h * (h - 1)
    cols = (np.arange(w) + 0.5) / w * (w - 1)
    out = _interp_axis(_interp_axis(a, rows, 0), cols, 1)
    return out.astype(np.float32)


def latlong_to_openexr(image) -> np.ndarray:
    """fresnelfit's ``LatLong`` image -> OpenEXR's lat-long convention (same size).

    Linear interpolation, wrapping around in longitude; OpenEXR's pole rows (first and last)
    are the mean of fresnelfit's first and last rows, so they are constant, as a pole is one
    direction.  The first and last columns (both on the seam) are equal.  A one-row image is
    OpenEXR's equator and a one-column image its ``u = 1/2`` meridian.
    """
    a = _as_float_image(image, "image")
    h, w = a.shape[:2]
    cols = _openexr_positions(w) * w - 0.5
    if w > 1:
        cols[-1] = cols[0]  # the seam: exactly equal columns
    rows = _openexr_positions(h) * h - 0.5
    out = _interp_axis(_interp_axis(a, cols, 1, period=w), rows, 0)
    if h > 1:
        out[0] = a[0].astype(np.float64).mean(axis=0)
        out[-1] = a[-1].astype(np.float64).mean(axis=0)
    return out.astype(np.float32)


# GL face table: direction = MA[k] + sc * SC[k] + tc * TC[k] for face k, (sc, tc) in [-1, 1].
_GL_MA = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_GL_SC = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], float)
_GL_TC = np.array([[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], float)
# OpenEXR's faces are GL's mirrored: columns reversed (+-X, +-Z) or rows reversed (+-Y).
_EXR_FLIP_AXIS = (1, 1, 0, 0, 1, 1)  # axis of the face array ([rows, cols, C]) that is reversed


def _check_cube(faces: np.ndarray, name: str) -> None:
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise ValueError(f"{name} must be [6, N, N, C] (GL face order); got shape {faces.shape}")


def cube_from_openexr(strip) -> np.ndarray:
    """An OpenEXR cube image (``ENVMAP_CUBE``, ``[6N, N, C]``) -> GL faces ``[6, N, N, C]``.

    Each OpenEXR face is mirrored into GL orientation (see the module docstring) and
    resampled from OpenEXR's edge-centred pixel grid (``k / (N - 1)``) onto the half-texel grid
    (``(j + 1/2) / N``) by linear interpolation; every GL texel centre lies inside its face, so
    no texel of a neighbouring face is needed.
    """
    a = _as_float_image(strip, "strip")
    h, w = a.shape[:2]
    if h != 6 * w:
        raise ValueError(f"strip must be N wide and 6N tall; got {w} x {h}")
    n = w
    pos = (np.arange(n) + 0.5) / n * (n - 1)
    out = np.empty((6, n, n, a.shape[-1]), np.float32)
    for k in range(6):
        face = np.flip(a[k * n : (k + 1) * n], axis=_EXR_FLIP_AXIS[k])
        out[k] = _interp_axis(_interp_axis(face, pos, 0), pos, 1)
    return out


def cube_to_openexr(faces) -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> an OpenEXR cube image ``[6N, N, C]`` (``ENVMAP_CUBE``).

    Each face is mirrored into OpenEXR's orientation and interpolated linearly at OpenEXR's
    edge-centred positions ``k / (N - 1)``.  Those on a face edge lie half a texel beyond the
    outermost texel centres: each face's own estimate there (its edge texels, interpolated
    along the edge) is averaged with that of the face across the edge (and of the third face
    at a cube corner), so the pixels that faces share come out exactly equal, as OpenEXR's
    layout has them.  The result is the map's seamless bilinear lookup
    (:meth:`fresnelfit.envmap.CubeMap.sample`) at OpenEXR's pixel directions.
    """
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    n = f.shape[1]
    if n == 1:
        # OpenEXR's one pixel per face is at the face centre, as fresnelfit's one texel is.
        return f.reshape(6, 1, f.shape[-1]).astype(np.float32)
    pos = np.arange(n) / (n - 1) * n - 0.5  # texel index of s = k / (N - 1), clamped at edges
    own = np.stack([_interp_axis(_interp_axis(f[k], pos, 0), pos, 1) for k in range(6)])
    # Points on face edges, keyed by their (unnormalised) direction on the cube's surface,
    # whose components are -1 + 2 m / (N - 1) for integers m in [0, N - 1].
    r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    edge = (r == 0) | (r == n - 1) | (c == 0) | (c == n - 1)
    k_idx, r_idx, c_idx = (
        np.repeat(np.arange(6), edge.sum()),
        np.tile(r[edge], 6),
        np.tile(c[edge], 6),
    )
    sc, tc = 2 * c_idx / (n - 1) - 1, 2 * r_idx / (n - 1) - 1
    d = _GL_MA[k_idx] + sc[:, None] * _GL_SC[k_idx] + tc[:, None] * _GL_TC[k_idx]
    m = np.rint((d + 1) * (n - 1) / 2).astype(np.int64)
    key = (m[:, 0] * n + m[:, 1]) * n + m[:, 2]
    _, group = np.unique(key, return_inverse=True)
    group = group.ravel()
    vals = own[k_idx, r_idx, c_idx]
    sums = np.zeros((group.max() + 1, vals.shape[-1]))
    np.add.at(sums, group, vals)
    counts = np.bincount(group)[:, None]
    own[k_idx, r_idx, c_idx] = sums[group] / counts[group]
    out = np.empty((6 * n, n, f.shape[-1]), np.float32)
    for k in range(6):
        out[k * n : (k + 1) * n] = np.flip(own[k], axis=_EXR_FLIP_AXIS[k])
    return out


def cube_to_strip(faces) -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> a ``[6N, N, C]`` strip, +X at the top (exact, unflipped)."""
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    return f.reshape(6 * f.shape[1], f.shape[2], f.shape[3]).copy()


def cube_from_strip(strip) -> np.ndarray:
    """A ``[6N, N, C]`` strip of GL faces -> ``[6, N, N, C]`` (exact)."""
    a = _as_float_image(strip, "strip")
    h, w = a.shape[:2]
    if h != 6 * w:
        raise ValueError(f"strip must be N wide and 6N tall; got {w} x {h}")
    return a.reshape(6, w, w, a.shape[-1]).copy()


def _check_cross_kind(kind) -> None:
    _check_choice(kind, "kind", CROSS_CELLS)


def cube_to_cross(faces, kind: str = "vertical") -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> a cross image; unused cells are 0 (exact).

    ``kind="vertical"``: ``[4N, 3N, C]`` (+Y above +Z; -X, +Z, +X in the second row; -Y below
    +Z, and -Z below -Y turned 180 degrees); ``"horizontal"``: ``[3N, 4N, C]`` (-X, +Z, +X, -Z
    in the middle row, +Y above and -Y below +Z).  See :data:`CROSS_CELLS`.
    """
    _check_cross_kind(kind)
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    n = f.shape[1]
    rows, cols = _CROSS_GRID[kind]
    out = np.zeros((rows * n, cols * n, f.shape[-1]), f.dtype)
    for k, (r, c, rot) in CROSS_CELLS[kind].items():
        out[r * n : (r + 1) * n, c * n : (c + 1) * n] = f[k, ::-1, ::-1] if rot else f[k]
    return out


def cube_from_cross(image, kind: str = "vertical") -> np.ndarray:
    """A cross image (see :func:`cube_to_cross`) -> GL faces ``[6, N, N, C]`` (exact)."""
    _check_cross_kind(kind)
    a = _as_float_image(image, "image")
    rows, cols = _CROSS_GRID[kind]
    h, w = a.shape[:2]
    if h % rows or w % cols or h // rows != w // cols:
        raise ValueError(f"a {kind} cross must be {cols}N wide and {rows}N tall; got {w} x {h}")
    n = h // rows
    out = np.empty((6, n, n, a.shape[-1]), a.dtype)
    for k, (r, c, rot) in CROSS_CELLS[kind].items():
        cell = a[r * n : (r + 1) * n, c * n : (c + 1) * n]
        out[k] = cell[::-1, ::-1] if rot else cell
    return out


def _cross_mask(kind: str, n: int) -> np.ndarray:
    rows, cols = _CROSS_GRID[kind]
    mask = np.zeros((rows * n, cols * n), bool)
    for r, c, _ in CROSS_CELLS[kind].values():
        mask[r * n : (r + 1) * n, c * n : (c + 1) * n] = True
    return mask


# ---- reading and writing environment maps ---------------------------------------------------

_ASPECTS = "2:1 -> latlong, 1:6 -> cube_strip, 3:4 -> cube_vcross, 4:3 -> cube_hcross"


def _layout_from_aspect(path: Path, shape: tuple[int, ...]) -> str:
    h, w = shape[:2]
    if w == 2 * h:
        return "latlong"
    if h == 6 * w:
        return "cube_strip"
    if 4 * w == 3 * h:
        return "cube_vcross"
    if 3 * w == 4 * h:
        return "cube_hcross"
    extra = (
        "; a square image may be a sphere map, a hemisphere or a paraboloid half: pass "
        "layout='sphere' or 'hemisphere', or a path with {half} for 'dual_paraboloid'"
        if w == h
        else ""
    )
    raise ValueError(
        f"{path}: cannot infer the environment-map layout of a {w} x {h} image: the header has "
        f"no 'envmap' or 'fresnelfit_layout' attribute and the aspect ratio fits none of "
        f"{_ASPECTS}{extra}; pass layout=... (one of {sorted(LAYOUTS)})"
    )


def _check_aspect(path: Path, layout: str, shape: tuple[int, ...], declared: bool = False) -> None:
    """Raise unless a ``W x H`` image can hold ``layout``.

    A lat-long image may have any size when the file's header declares it (fresnelfit writes
    every LatLong, e.g. the 1 x 3 last level of a chain of a 3 x 6 map, and OpenEXR's envmap
    attribute allows any size); read without that declaration it must be 2:1, so that another
    layout is not mistaken for one.
    """
    h, w = shape[:2]
    ok, want = True, ""
    if layout in ("latlong", "openexr_latlong"):
        ok = declared or w == 2 * h
        want = (
            "2:1 (W = 2 H; a lat-long file of another size is read when its header declares "
            "the layout, as fresnelfit's and OpenEXR's do)"
        )
    elif layout in ("cube_strip", "openexr_cube"):
        ok, want = (h == 6 * w), "1:6 (N wide, 6N tall)"
    elif layout == "cube_vcross":
        ok, want = (w % 3 == 0 and h % 4 == 0 and w // 3 == h // 4), "3:4 (3N x 4N)"
    elif layout == "cube_hcross":
        ok, want = (w % 4 == 0 and h % 3 == 0 and w // 4 == h // 3), "4:3 (4N x 3N)"
    else:
        ok, want = (w == h), "1:1 (square)"
    if not ok:
        raise ValueError(
            f"{path}: a {w} x {h} image does not fit layout {layout!r}, which needs {want}"
        )


def _handle_pixels(path: Path, image: np.ndarray, nonfinite: str, mask=None) -> np.ndarray:
    """Reject or clean NaN/Inf pixels; warn about negative values."""
    region = image if mask is None else image[mask]
    bad = ~np.isfinite(region)
    if bad.any():
        full = ~np.isfinite(image) if mask is None else (~np.isfinite(image)) & mask[..., None]
        idx = tuple(int(i) for i in np.argwhere(full)[0])
        where = f"first at (row {idx[0]}, column {idx[1]}, channel {idx[2]}): {image[idx]}"
        if nonfinite == "raise":
            raise ValueError(
                f"{path}: {int(bad.sum())} NaN or Inf pixel values, {where}; pass "
                "nonfinite='clean' to replace them with 0"
            )
        warnings.warn(
            f"{path}: replaced {int(bad.sum())} NaN or Inf pixel values with 0, {where}",
            NonFinitePixelsWarning,
            stacklevel=4,
        )
        image = np.where(full, np.float32(0), image)
        region = image if mask is None else image[mask]
    neg = region < 0
    if neg.any():
        warnings.warn(
            f"{path}: {int(neg.sum())} negative pixel values (minimum {float(region.min()):.6g});"
            " kept as they are",
            NegativeRadianceWarning,
            stacklevel=4,
        )
    return image


def _template(path: Path, key: str) -> str:
    s = str(path)
    if "{" + key + "}" not in s:
        return ""
    return s


def _expand(template: str, key: str, value: str) -> Path:
    return Path(template.replace("{" + key + "}", value))


def _declared(attrs: dict) -> str | None:
    if attrs.get("fresnelfit_layout") in LAYOUTS:
        return attrs["fresnelfit_layout"]
    if attrs.get("envmap") == "latlong":
        return "openexr_latlong"
    if attrs.get("envmap") == "cube":
        return "openexr_cube"
    return None


def read_envmap_arrays(
    path, layout: str | None = None, *, nonfinite: str = "raise", channels=None
) -> EnvmapArrays:
    """Read an environment map into plain arrays in fresnelfit's conventions.

    See :func:`read_envmap` for the arguments; returns :class:`EnvmapArrays`.
    """
    path = _as_path(path)
    _check_layout(layout)
    _check_choice(nonfinite, "nonfinite", ("raise", "clean"))
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and half_t:
        raise ValueError(f"path must not hold both {{face}} and {{half}}; got {path}")
    if layout is None:
        layout = "cube_faces" if face_t else "dual_paraboloid" if half_t else None
    if layout == "cube_faces" and not face_t:
        raise ValueError(
            f"layout 'cube_faces' needs a path with {{face}} (px, nx, ...); got {path}"
        )
    if layout == "dual_paraboloid" and not half_t:
        raise ValueError(
            f"layout 'dual_paraboloid' needs a path with {{half}} (front, back); got {path}"
        )
    if layout in ("cube_faces", "dual_paraboloid"):
        key, names, template = (
            ("face", FACE_FILE_NAMES, face_t)
            if layout == "cube_faces"
            else ("half", _HALVES, half_t)
        )
        files = [_expand(template, key, nm) for nm in names]
        missing = [str(p) for p in files if not p.exists()]
        if missing:
            raise FileNotFoundError(
                f"layout {layout!r} needs {len(files)} files; missing: {', '.join(missing)}"
            )
        layers, rotation = [], None
        for p in files:
            image, attrs, _ = _read_any(p, channels)
            _check_aspect(p, layout, image.shape)
            layers.append(_handle_pixels(p, image, nonfinite))
            if rotation is None:
                rotation = attrs.get("fresnelfit_rotation")
        shapes = {a.shape for a in layers}
        if len(shapes) != 1:
            raise ValueError(
                f"the {len(files)} files of {template} differ in shape: "
                + ", ".join(f"{p.name} {a.shape}" for p, a in zip(files, layers, strict=True))
            )
        return EnvmapArrays(LAYOUTS[layout], np.stack(layers), rotation, layout)

    image, attrs, _ = _read_any(path, channels)
    declared = _declared(attrs)
    if layout is None:
        layout = declared or _layout_from_aspect(path, image.shape)
        if layout in ("cube_faces", "dual_paraboloid"):
            raise ValueError(
                f"{path}: the file is one {'face' if layout == 'cube_faces' else 'half'} of a "
                f"{layout!r} map; read it with a path holding "
                f"{{{'face' if layout == 'cube_faces' else 'half'}}}"
            )
    elif declared is not None and declared != layout:
        warnings.warn(
            f"{path}: the header declares layout {declared!r} but layout={layout!r} was "
            "asked for; reading it as asked",
            LayoutWarning,
            stacklevel=3,
        )
    _check_aspect(path, layout, image.shape, declared=layout == declared)
    rotation = attrs.get("fresnelfit_rotation")
    h = image.shape[0]
    if layout in ("cube_vcross", "cube_hcross"):
        kind = "vertical" if layout == "cube_vcross" else "horizontal"
        mask = _cross_mask(kind, h // _CROSS_GRID[kind][0])
        image = _handle_pixels(path, image, nonfinite, mask)
        layers = cube_from_cross(image, kind)
    else:
        image = _handle_pixels(path, image, nonfinite)
        if layout == "openexr_latlong":
            layers = latlong_from_openexr(image)[None]
        elif layout == "openexr_cube":
            layers = cube_from_openexr(image)
        elif layout == "cube_strip":
            layers = cube_from_strip(image)
        else:
            layers = image[None]
    return EnvmapArrays(LAYOUTS[layout], np.ascontiguousarray(layers), rotation, layout)


def _envmap():
    try:
        from . import envmap
    except ImportError as e:  # pragma: no cover - only while fresnelfit.envmap is missing
        raise ImportError("reading and writing map objects needs fresnelfit.envmap") from e
    return envmap


def read_envmap(path, layout: str | None = None, *, nonfinite: str = "raise", channels=None):
    """Read an environment map from an OpenEXR or Radiance ``.hdr`` file (or several).

    ``layout``: one of :data:`LAYOUTS` (see the module docstring), or ``None`` to take it from
    the header (``fresnelfit_layout``, or OpenEXR's ``envmap`` attribute, read in OpenEXR's
    conventions), a ``{face}``/``{half}`` placeholder in ``path``, or the aspect ratio
    (2:1 latlong, 1:6 cube_strip, 3:4 cube_vcross, 4:3 cube_hcross).  An explicit layout that
    contradicts the header is followed, with a :class:`LayoutWarning`.

    ``nonfinite``: "raise" (default) rejects NaN or Inf pixels with a ``ValueError`` naming
    the count and the first; "clean" replaces them with 0 and warns
    (:class:`NonFinitePixelsWarning`).  Negative values are kept and reported with a
    :class:`NegativeRadianceWarning` (count and minimum).  ``channels``: OpenEXR channels to
    read (see :func:`read_exr`).  A rotation stored by :func:`write_envmap` is restored.

    Returns a :mod:`fresnelfit.envmap` map (``LatLong``, ``CubeMap``, ``DualParaboloid``,
    ``SphereMap`` or ``Hemisphere``).
    """
    data = read_envmap_arrays(path, layout, nonfinite=nonfinite, channels=channels)
    return _build_map(data.kind, data.layers, data.rotation)


def _build_map(kind: str, layers: np.ndarray, rotation):
    envmap = _envmap()
    cls = envmap.map_class(kind)
    if kind == "cube":
        return cls(layers, rotation=rotation)
    if kind == "dual_paraboloid":
        return cls(layers[0], layers[1], rotation=rotation)
    return cls(layers[0], rotation=rotation)


def _map_arrays(m) -> tuple[str, np.ndarray, np.ndarray | None]:
    envmap = _envmap()
    if not isinstance(m, envmap.AbstractEnvMap):
        raise TypeError(
            f"envmap must be a fresnelfit.envmap map (LatLong, CubeMap, ...); got "
            f"{type(m).__name__}"
        )
    layers = np.asarray(m.levels[0], dtype=np.float32)
    rotation = np.asarray(m.rotation, dtype=np.float32)
    if np.array_equal(rotation, np.eye(3, dtype=np.float32)):
        rotation = None
    return type(m).kind, layers, rotation


def _write_opts(dtype, compression, tiled, tile_size) -> dict:
    _float_dtype(dtype)
    _compression(compression)
    _tile_size(tiled, tile_size)
    return {"dtype": dtype, "compression": compression, "tiled": tiled, "tile_size": tile_size}


def write_envmap_arrays(
    path,
    kind: str,
    layers,
    layout: str | None = None,
    *,
    rotation=None,
    dtype="float32",
    compression="zip",
    tiled: bool = False,
    tile_size: int | tuple[int, int] = 64,
) -> list[Path]:
    """Write a map given as arrays (``kind``, ``layers [L, H, W, C]``); see :func:`write_envmap`."""
    path = _as_path(path)
    _check_choice(kind, "kind", _LAYERS)
    _check_layout(layout)
    a = _as_float_image(layers, "layers", ndim=(4,))
    if a.shape[0] != _LAYERS[kind]:
        raise ValueError(
            f"layers of a {kind} map must have {_LAYERS[kind]} layer(s); got shape {a.shape}"
        )
    if kind != "latlong" and a.shape[1] != a.shape[2]:
        raise ValueError(f"layers of a {kind} map must be square; got shape {a.shape}")
    a = a.astype(np.float32)
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"the map has {int(bad.sum())} NaN or Inf values (first at (layer, row, column, "
            f"channel) {idx}); environment-map files must be finite"
        )
    opts = _write_opts(dtype, compression, tiled, tile_size)
    nch = a.shape[-1]
    if nch not in _DEFAULT_CHANNELS:
        # Names that OpenEXR's readers (and read_exr's default order) keep in this order.
        opts["channels"] = [f"C{k:0{len(str(nch - 1))}d}" for k in range(nch)]
    if rotation is not None:
        rotation = _check_rotation(rotation)
    layout, paths = _output_paths(path, kind, layout, channels=nch)
    base: dict[str, Any] = {}
    if rotation is not None:
        base["fresnelfit_rotation"] = rotation
    files: list[tuple[Path, Any, dict]] = []
    if layout == "cube_faces":
        for k, p in enumerate(paths):
            attrs = dict(base, fresnelfit_layout=layout, fresnelfit_face=_FACE_LABELS[k])
            files.append((p, a[k], attrs))
    elif layout == "dual_paraboloid":
        for k, p in enumerate(paths):
            attrs = dict(base, fresnelfit_layout=layout, fresnelfit_half=_HALVES[k])
            files.append((p, a[k], attrs))
    elif layout == "openexr_latlong":
        files.append((path, latlong_to_openexr(a[0]), dict(base, envmap="latlong")))
    elif layout == "openexr_cube":
        files.append((path, cube_to_openexr(a), dict(base, envmap="cube")))
    else:
        if layout == "cube_strip":
            image = cube_to_strip(a)
        elif layout in ("cube_vcross", "cube_hcross"):
            image = cube_to_cross(a, "vertical" if layout == "cube_vcross" else "horizontal")
        else:
            image = a[0]
        files.append((path, image, dict(base, fresnelfit_layout=layout)))
    # All files go to temporary names first and are renamed only when every one was written
    # (inside a caller's transaction, when the caller's whole group was).
    with transaction():
        for p, image, attrs in files:
            with atomic_path(p) as tmp:
                _write_any(tmp, p, image, attrs, opts)
    return [p for p, _, _ in files]


def _output_paths(
    path, kind: str, layout: str | None = None, *, channels: int | None = None
) -> tuple[str, list[Path]]:
    """The layout :func:`write_envmap` uses for a ``kind`` map at ``path``, and the files it
    writes; raises (writing nothing) for every problem it can see before any pixel is made:
    a layout of another kind, a missing or misplaced ``{face}``/``{half}``, an unknown file
    type, OpenEXR's layouts in a ``.hdr`` file, ``channels`` a ``.hdr`` cannot store, a
    folder that does not exist, an output that may not be replaced (read-only, a folder)."""
    from ._files import resolve_target

    path = _as_path(path)
    _check_choice(kind, "kind", _LAYERS)
    _check_layout(layout)
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and half_t:
        raise ValueError(f"path must not hold both {{face}} and {{half}}; got {path}")
    if layout is None:
        layout = _DEFAULT_LAYOUT[kind]
        if kind == "cube" and face_t:
            layout = "cube_faces"
    if LAYOUTS[layout] != kind:
        raise ValueError(
            f"layout {layout!r} stores a {LAYOUTS[layout]} map; got a {kind} map (convert it "
            f"with fresnelfit.envmap.resample(map, {LAYOUTS[layout]!r}, resolution) first)"
        )
    if layout == "cube_faces" and not face_t:
        raise ValueError(
            f"layout 'cube_faces' needs a path with {{face}} (px, nx, ...); got {path}"
        )
    if layout == "dual_paraboloid" and not half_t:
        raise ValueError(
            f"layout 'dual_paraboloid' needs a path with {{half}} (front, back); got {path}"
        )
    if layout not in ("cube_faces", "dual_paraboloid") and (face_t or half_t):
        raise ValueError(f"layout {layout!r} writes one file; path must not hold {{face}}/{{half}}")
    if layout == "cube_faces":
        paths = [_expand(face_t, "face", nm) for nm in FACE_FILE_NAMES]
    elif layout == "dual_paraboloid":
        paths = [_expand(half_t, "half", nm) for nm in _HALVES]
    else:
        paths = [path]
    for p in paths:
        resolve_target(p)  # a folder, a device, a read-only file: said as such
        suffix = p.suffix.lower()
        if suffix not in (".exr", *_HDR_EXTENSIONS):
            raise ValueError(f"cannot write {p}: unknown file type {p.suffix!r} (use .exr or .hdr)")
        if suffix in _HDR_EXTENSIONS and layout.startswith("openexr_"):
            raise ValueError(f"cannot write {p}: OpenEXR's envmap layouts need an .exr file")
        if suffix in _HDR_EXTENSIONS and channels is not None and channels not in (1, 3):
            raise ValueError(
                f"cannot write {p}: .hdr stores 1 or 3 channels; the map has {channels} (use an "
                ".exr file)"
            )
    return layout, paths


def _input_paths(path, layout: str | None = None) -> list[Path]:
    """The files :func:`read_envmap` reads for ``path`` and ``layout`` (six for ``{face}``,
    two for ``{half}``, else ``path``)."""
    path = _as_path(path)
    _check_layout(layout)
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and layout in (None, "cube_faces"):
        return [_expand(face_t, "face", nm) for nm in FACE_FILE_NAMES]
    if half_t and layout in (None, "dual_paraboloid"):
        return [_expand(half_t, "half", nm) for nm in _HALVES]
    return [path]


def write_envmap(
    path,
    envmap,
    layout: str | None = None,
    *,
    dtype="float32",
    compression="zip",
    tiled: bool = False,
    tile_size: int | tuple[int, int] = 64,
) -> list[Path]:
    """Write a :mod:`fresnelfit.envmap` map to ``path`` (.exr, or .hdr for 1 or 3 channels).

    ``layout``: one of :data:`LAYOUTS` that stores the map's kind (see the module docstring);
    by default ``latlong``, ``cube_strip`` (``cube_faces`` for a path with ``{face}``),
    ``dual_paraboloid`` (the path needs ``{half}``), ``sphere`` or ``hemisphere``.  Level 0 is
    written; a rotation other than the identity is stored in a ``fresnelfit_rotation``
    attribute.  ``dtype``, ``compression``, ``tiled``, ``tile_size``: as :func:`write_exr`.
    Multi-file layouts are written all or nothing.  Returns the paths written.
    """
    kind, layers, rotation = _map_arrays(envmap)
    return write_envmap_arrays(
        path,
        kind,
        layers,
        layout,
        rotation=rotation,
        dtype=dtype,
        compression=compression,
        tiled=tiled,
        tile_size=tile_size,
    )


# ---- previews -------------------------------------------------------------------------------


def _srgb_encode(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _preview_image(kind: str, layers: np.ndarray) -> np.ndarray:
    if kind == "cube":
        # GL's faces, laid out unflipped, show the cube from outside (text reads mirrored);
        # the mirrored cross shows it as seen from the centre, like the lat-long preview.
        return cube_to_cross(layers, "horizontal")[:, ::-1]
    if kind == "dual_paraboloid":
        return np.concatenate([layers[0], layers[1]], axis=1)
    return layers[0]


def write_preview(path, envmap, *, exposure: float = 0.0, gamma="srgb") -> Path:
    """Write an 8-bit PNG preview of any map (cubes as a horizontal cross seen from the centre,
    i.e. the ``cube_hcross`` file layout mirrored left-right so that the scene reads as it
    does in a lat-long preview; paraboloid halves side by side, front on the left).

    ``exposure`` in stops (values are scaled by ``2 ** exposure``, then clipped to [0, 1]);
    ``gamma``: "srgb" (the sRGB transfer curve) or a positive number ``g`` (``x ** (1/g)``;
    1 for linear).  1 channel is written grey, 3 or 4 as RGB (alpha is dropped).
    """
    path = _as_path(path)
    if isinstance(exposure, bool | np.bool_) or not isinstance(exposure, numbers.Real):
        raise TypeError(f"exposure must be a number of stops; got {exposure!r}")
    exposure = _check_real(exposure, "exposure")
    if not (
        (isinstance(gamma, str) and gamma == "srgb")
        or (
            isinstance(gamma, numbers.Real)
            and not isinstance(gamma, bool | np.bool_)
            and math.isfinite(gamma)
            and gamma > 0
        )
    ):
        raise ValueError(f"gamma must be 'srgb' or a positive number; got {gamma!r}")
    if path.suffix.lower() != ".png":
        raise ValueError(f"cannot write {path}: a preview is a .png file; got {path.suffix!r}")
    kind, layers, _ = _map_arrays(envmap)
    image = _preview_image(kind, layers).astype(np.float64)
    c = image.shape[-1]
    if c not in (1, 3, 4):
        raise ValueError(f"a preview needs 1, 3 or 4 channels; the map has {c}")
    image = image[..., :3] if c >= 3 else image[..., 0]
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.clip(np.nan_to_num(image * 2.0**exposure, nan=0.0), 0.0, 1.0)
        x = _srgb_encode(x) if gamma == "srgb" else np.power(x, 1.0 / gamma)
    pixels = np.round(x * 255).astype(np.uint8)
    from PIL import Image

    img = Image.fromarray(pixels)  # uint8 [H, W] -> L, [H, W, 3] -> RGB
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")
    return path
