"""OpenEXR files, through the ``OpenEXR`` package: :func:`read_exr` and :func:`write_exr`, and
the header checks (structure, truncation, size claims against the file and memory) made before
the library reads a file."""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .._files import atomic_path
from .._validate import check_memory
from ._common import _as_float_image, _as_path, _is_int
from ._open import open_regular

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


def _check_exr_structure(f: BinaryIO, path: Path) -> None:
    """Raise ``ValueError`` if the open file ``f`` (``path`` names it) is not an OpenEXR file
    or is cut short.

    The OpenEXR library reads a cut file without an error when the missing bytes hold only
    chunks it does not decode (smaller mip levels), or prints a warning and returns no data;
    this check parses the header and the chunk offset table and makes sure the last chunk
    lies within the file.  Multi-part and deep files are left to the library.
    """
    size = f.seek(0, os.SEEK_END)
    f.seek(0)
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
    The file is opened once and read only through that descriptor.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is not
    OpenEXR, is truncated, lacks a requested channel, whose header claims an image larger
    than the file could hold or than memory can (single-part files; checked before the OpenEXR
    library allocates it), or whose data window (the pixels stored) is not its display window
    (the image's frame): such a file is refused, naming both windows, rather than returned at
    the data window's size or placed into the display window.
    """
    path = _as_path(path)
    with open_regular(path) as f:
        return _read_exr_stream(f, path, channels)


def _window(box) -> str:
    (x0, y0), (x1, y1) = ((int(v) for v in corner) for corner in box)
    return f"columns {x0} to {x1}, rows {y0} to {y1}"


def _windows_differ(path: Path, header: dict) -> str | None:
    """The refusal of a file whose data window is not its display window, or None."""
    data, display = header.get("dataWindow"), header.get("displayWindow")
    if data is None or display is None or _window(data) == _window(display):
        return None
    return (
        f"{path}: the data window ({_window(data)}) is not the display window "
        f"({_window(display)}); only images whose stored pixels fill the display window "
        "exactly are read"
    )


def _read_exr_stream(f: BinaryIO, path: Path, channels=None) -> tuple[np.ndarray, dict]:
    """:func:`read_exr` of the open binary file ``f`` (``path`` names it in messages), read
    from ``f`` alone."""
    _check_exr_structure(f, path)
    f.seek(0)
    exr = _openexr()
    try:
        with exr.File(f, separate_channels=True) as ef:
            header = dict(ef.header())
            refusal = _windows_differ(path, header)
            channels_read = () if refusal else ef.channels().items()
            arrays = {name: np.array(ch.pixels) for name, ch in channels_read}
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"{path}: OpenEXR could not read the file: {e}") from e
    if refusal:
        raise ValueError(refusal)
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
