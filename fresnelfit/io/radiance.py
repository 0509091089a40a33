"""Radiance RGBE (``.hdr``) files: :func:`read_hdr` and :func:`write_hdr`, with run-length
encoded (new and old style) and flat scanlines and every orientation of the resolution string."""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .._files import atomic_path
from .._validate import check_finite_array, check_memory
from ._common import NegativeRadianceWarning, _as_float_image, _as_path
from ._open import open_regular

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
    The file is opened once and read only through that descriptor.
    """
    path = _as_path(path)
    with open_regular(path) as f:
        return _read_hdr_stream(f, path)


def _read_hdr_stream(f: BinaryIO, path: Path) -> tuple[np.ndarray, dict]:
    """:func:`read_hdr` of the open binary file ``f`` (``path`` names it in messages)."""
    buf = f.read()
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
    check_finite_array(
        a, "Radiance HDR cannot store NaN or Inf pixels", index="(row, column, channel)"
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
