"""fresnelfit.io and fresnelfit.envmap's conversions on bad input: headers whose size claims
cannot be true or cannot fit in memory are refused before anything is allocated, and concrete
arguments are checked at the public boundary (ValueError/TypeError naming the argument)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import jax
import numpy as np
import pytest

from fresnelfit import envmap, io
from fresnelfit._validate import RequestTooLargeError

# ---- Radiance .hdr headers -------------------------------------------------------------------


def _hdr(tmp_path: Path, resolution: bytes, pixels: bytes = b"abcd", name="h.hdr") -> Path:
    path = tmp_path / name
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + resolution + b"\n" + pixels)
    return path


def test_hdr_size_claim_is_checked_against_the_file_before_allocating(tmp_path):
    path = _hdr(tmp_path, b"-Y 99999999 +X 99999999")
    # Without the check this asks NumPy for 99999999^2 * 4 bytes (35.5 PiB) and fails with a
    # MemoryError; the check refuses it from the file's size alone.
    with pytest.raises(ValueError, match=r"h\.hdr: truncated or corrupt .* 99999999 x 99999999"):
        io.read_hdr(path)
    with pytest.raises(ValueError, match=r"h\.hdr: truncated or corrupt"):
        io.read_envmap(path)
    # X-major orientation: the width is the first number.
    path = _hdr(tmp_path, b"+X 7 -Y 99999999")
    with pytest.raises(ValueError, match=r"a 7 x 99999999 image"):
        io.read_hdr(path)
    # A size with more digits than any 32-bit image is a bad resolution line, not an int error.
    path = _hdr(tmp_path, b"-Y " + b"9" * 5000 + b" +X 4")
    with pytest.raises(ValueError, match="bad Radiance resolution line"):
        io.read_hdr(path)


def test_hdr_that_fits_the_file_but_not_memory_is_refused(tmp_path, monkeypatch):
    # Old-style run-length encoding lets a tiny file claim a huge scanline: one pixel, then run
    # markers (1, 1, 1, k) that each multiply the run by 256.
    line = bytes((10, 20, 30, 128)) + bytes((1, 1, 1, 255)) * 4
    path = _hdr(tmp_path, b"-Y 1 +X 4294967295", line)
    with pytest.raises(RequestTooLargeError, match=r"h\.hdr: reading its 4294967295 x 1 image"):
        io.read_hdr(path)
    # The same refusal below any machine's memory, with the limit lowered.
    image = np.ones((16, 32, 3), np.float32)
    io.write_hdr(tmp_path / "ok.hdr", image)
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", "1000")
    with pytest.raises(RequestTooLargeError, match=r"ok\.hdr: .* more than the 1000 B"):
        io.read_hdr(tmp_path / "ok.hdr")
    monkeypatch.delenv("FRESNELFIT_MEMORY_LIMIT")
    # RGBE keeps 8 mantissa bits and decodes half a step up (write_hdr's documented bound).
    np.testing.assert_allclose(io.read_hdr(tmp_path / "ok.hdr")[0], image, rtol=1 / 256)


def test_hdr_bad_exposure(tmp_path):
    image = np.ones((2, 2, 3), np.float32)
    io.write_hdr(tmp_path / "e.hdr", image)
    data = (tmp_path / "e.hdr").read_bytes().replace(b"FORMAT=", b"EXPOSURE=1e-300\nFORMAT=")
    (tmp_path / "e.hdr").write_bytes(data)
    with pytest.raises(ValueError, match=r"e\.hdr: bad EXPOSURE"):
        io.read_hdr(tmp_path / "e.hdr")


# ---- OpenEXR headers ---------------------------------------------------------------------------


def _patch_attr(data: bytes, name: bytes, value: bytes) -> bytes:
    start = data.index(name + b"\0")
    size_at = data.index(b"\0", start + len(name) + 1) + 1
    (n,) = struct.unpack("<i", data[size_at : size_at + 4])
    assert n == len(value)
    return data[: size_at + 4] + value + data[size_at + 4 + n :]


def _insert_attr(data: bytes, name: bytes, type_name: bytes, value: bytes) -> bytes:
    attr = name + b"\0" + type_name + b"\0" + struct.pack("<i", len(value)) + value
    return data[:8] + attr + data[8:]  # right after the magic number and version


def test_exr_data_window_claims_are_checked_before_allocating(tmp_path, monkeypatch):
    io.write_exr(tmp_path / "s.exr", np.ones((4, 8, 3), np.float32))
    data = (tmp_path / "s.exr").read_bytes()
    big = _patch_attr(data, b"dataWindow", struct.pack("<4i", 0, 0, 99999998, 99999998))
    (tmp_path / "big.exr").write_bytes(big)
    # 10^8 scanlines need a 50 MB chunk table (zip: 16 lines a chunk) that a 400-byte file lacks.
    with pytest.raises(ValueError, match=r"big\.exr: truncated or corrupt OpenEXR file"):
        io.read_exr(tmp_path / "big.exr")
    # A claim the file could hold (1 x 200 chunks) but memory cannot: refused before OpenEXR
    # allocates it.
    wide = _patch_attr(data, b"dataWindow", struct.pack("<4i", 0, 0, 2**31 - 2, 3))
    (tmp_path / "wide.exr").write_bytes(wide)
    with pytest.raises(RequestTooLargeError, match=r"wide\.exr: reading its 2147483647 x 4"):
        io.read_exr(tmp_path / "wide.exr")
    monkeypatch.setenv("FRESNELFIT_MEMORY_LIMIT", "100")
    with pytest.raises(RequestTooLargeError, match=r"s\.exr: reading its 8 x 4 image"):
        io.read_envmap(tmp_path / "s.exr")


def test_exr_chunk_counts_are_checked_before_reading_the_table(tmp_path):
    io.write_exr(tmp_path / "s.exr", np.ones((4, 8, 3), np.float32))
    data = (tmp_path / "s.exr").read_bytes()
    for count, match in [(-5, "negative chunk count"), (2**31 - 1, "chunk offset table of")]:
        path = tmp_path / "c.exr"
        path.write_bytes(_insert_attr(data, b"chunkCount", b"int", struct.pack("<i", count)))
        with pytest.raises(ValueError, match=rf"c\.exr: .*{match}"):
            io.read_exr(path)


def _windowed_exr(path: Path, image: np.ndarray, origin: tuple[int, int], display: int) -> Path:
    """An EXR storing ``image`` as its data window at (column, row) ``origin`` of a
    ``display`` x ``display`` display window (write_exr always writes the two equal)."""
    import OpenEXR

    (x0, y0), (h, w) = origin, image.shape[:2]
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        "displayWindow": (np.array([0, 0], np.int32), np.array([display - 1] * 2, np.int32)),
        "dataWindow": (np.array([x0, y0], np.int32), np.array([x0 + w - 1, y0 + h - 1], np.int32)),
    }
    with OpenEXR.File(header, {"RGB": np.ascontiguousarray(image, np.float32)}) as f:
        f.write(str(path))
    return path


def test_exr_whose_data_window_is_not_its_display_window_is_refused(tmp_path):
    # A 4 x 4 data window at (2, 2) in an 8 x 8 frame: read before as a 4 x 4 image, as if the
    # stored pixels were the whole picture.
    path = _windowed_exr(tmp_path / "w.exr", np.ones((4, 4, 3)), (2, 2), 8)
    windows = (
        r"w\.exr: the data window \(columns 2 to 5, rows 2 to 5\) is not the display window "
        r"\(columns 0 to 7, rows 0 to 7\)"
    )
    with pytest.raises(ValueError, match=windows):
        io.read_exr(path)
    with pytest.raises(ValueError, match=windows):
        io.read_envmap(path, "sphere")
    # The same file with the two windows equal is read.
    path = _windowed_exr(tmp_path / "o.exr", np.full((8, 8, 3), 2.0), (0, 0), 8)
    np.testing.assert_array_equal(io.read_exr(path)[0], np.full((8, 8, 3), 2.0, np.float32))


def test_a_file_name_that_is_not_utf8_is_read(tmp_path):
    # b"\xff.exr" is "\udcff.exr" to Python; OpenEXR refused such a str path with a hint
    # meant for programmers ("pass a filesystem path as str").
    image = np.arange(8 * 8 * 3, dtype=np.float32).reshape(8, 8, 3)
    io.write_exr(tmp_path / "a.exr", image)
    os.rename(tmp_path / "a.exr", os.fsencode(tmp_path) + b"/\xff.exr")
    np.testing.assert_array_equal(io.read_exr(tmp_path / "\udcff.exr")[0], image)
    assert io.read_envmap(tmp_path / "\udcff.exr", "sphere").resolution == (8, 8)


# ---- arguments ---------------------------------------------------------------------------------


def test_io_arguments_are_checked(tmp_path, rng):
    image = rng.random((4, 8, 3)).astype(np.float32)
    m = envmap.LatLong(image)
    with pytest.raises(ValueError, match="path must name a file"):
        io.write_exr("", image)
    with pytest.raises(ValueError, match="path must not contain a NUL"):
        io.read_envmap("a\0b.exr")
    with pytest.raises(TypeError, match="image must be an array of real numbers"):
        io.write_exr(tmp_path / "x.exr", [[1.0, 2.0], [3.0]])  # ragged
    with pytest.raises(TypeError, match="channels must be a sequence of non-empty str"):
        io.write_exr(tmp_path / "x.exr", image, channels=3)
    with pytest.raises(ValueError, match="tile_size must be a positive int"):
        io.write_exr(tmp_path / "x.exr", image, tiled=True, tile_size=0)
    io.write_exr(tmp_path / "t.exr", image, tiled=True, tile_size=np.int64(2))  # NumPy ints
    np.testing.assert_array_equal(io.read_exr(tmp_path / "t.exr")[0], image)
    with pytest.raises(TypeError, match="header must be a dict"):
        io.write_hdr(tmp_path / "x.hdr", image, header=["a=b"])
    with pytest.raises(ValueError, match="must be Latin-1 text"):
        io.write_hdr(tmp_path / "x.hdr", image, header={"NOTE": "snowman \u2603"})
    with pytest.raises(ValueError, match="must not contain a newline"):
        io.write_hdr(tmp_path / "x.hdr", image, header={"NOTE": "a\rb"})
    with pytest.raises(ValueError, match="exposure must be finite"):
        io.write_preview(tmp_path / "x.png", m, exposure=float("nan"))
    with pytest.raises(ValueError, match=r"a PNG is a \.png file"):
        io.write_preview(tmp_path / "x.exr", m)
    io.write_preview(tmp_path / "p.png", m, exposure=np.float32(1.0), gamma=np.float32(2.2))
    with pytest.raises(ValueError, match="layers of a sphere map must be square"):
        io.write_envmap_arrays(tmp_path / "x.exr", "sphere", image[None])
    with pytest.raises(TypeError, match="must be a concrete array"):
        jax.jit(lambda a: io.write_exr(tmp_path / "x.exr", a) and a)(image)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png", "t.exr"]


def test_writer_checks_outputs_before_writing_any_file(tmp_path, rng):
    cube = envmap.CubeMap(rng.random((6, 2, 2, 4)).astype(np.float32))
    (tmp_path / "c_nz.exr").write_text("old")  # the last face's file is read-only
    (tmp_path / "c_nz.exr").chmod(0o444)
    with pytest.raises(PermissionError, match=r"c_nz\.exr: the file is read-only"):
        io.write_envmap(tmp_path / "c_{face}.exr", cube)
    with pytest.raises(ValueError, match=r"\.hdr stores 1 or 3 channels; the map has 4"):
        io.write_envmap(tmp_path / "d_{face}.hdr", cube)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c_nz.exr"]
    assert (tmp_path / "c_nz.exr").read_text() == "old"


# ---- fresnelfit.envmap's conversions -------------------------------------------------------------


def test_resample_and_from_function_refuse_requests_too_large_before_allocating(rng):
    src = envmap.LatLong(rng.random((4, 8, 3)).astype(np.float32))
    # 6 x 10^12 texels x 4 lookups: about a petabyte; refused by the estimate at once.
    with pytest.raises(RequestTooLargeError, match=r"resampling a latlong map .* into a cube"):
        envmap.resample(src, "cube", 1_000_000)
    with pytest.raises(RequestTooLargeError, match=r"with 100000 x 100000 samples"):
        envmap.resample(src, "sphere", 2, supersample=100_000)
    with pytest.raises(RequestTooLargeError, match="tabulating a function"):
        envmap.from_function("latlong", lambda d: d, (100_000, 10_000_000))


def test_conversion_arguments_are_checked(rng):
    src = envmap.LatLong(rng.random((4, 8, 3)).astype(np.float32))
    got = envmap.resample(src, "sphere", np.int64(4), supersample=np.int32(1))  # NumPy ints
    assert got.resolution == (4, 4)
    with pytest.raises(TypeError, match="fn must be a function"):
        envmap.from_function("cube", 3.0, 4)
    with pytest.raises(ValueError, match="size for cube must be a positive int N"):
        envmap.resample(src, "cube", True)
    with pytest.raises(ValueError, match="supersample must be a positive integer"):
        envmap.resample(src, "cube", 4, supersample=2.0)
    with pytest.raises(ValueError, match="lod must be finite"):
        envmap.resample(src, "cube", 4, lod=float("nan"))
    with pytest.raises(ValueError, match="lod must be one real number"):
        envmap.resample(src, "cube", 4, lod=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"lod > 0 needs a mip chain"):
        envmap.resample(src, "cube", 4, lod=1.0)
    with pytest.raises(TypeError, match="src must be an environment map"):
        envmap.resample(np.zeros((4, 8, 3)), "cube", 4)
    with pytest.raises(ValueError, match="kind must be one of"):
        envmap.resample(src, "octahedral", 4)
