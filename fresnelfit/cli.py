"""The ``fresnelfit`` command line.

``fresnelfit demo`` runs the main job; ``fresnelfit study ...`` runs one accuracy study;
``convert`` and ``prefilter`` work on environment-map files.  Heavy imports (JAX, matplotlib)
happen inside the commands so that ``--help`` is instant.

Every command writes its files all or nothing (:func:`fresnelfit._files.transaction`): they go
to temporary names and are renamed into place only when every one of them was written, so a
failure leaves no new file and every existing one as it was.  ``convert`` and ``prefilter``
refuse to overwrite their input unless given ``--force``.  Every failure ends in one line
``fresnelfit: error: ...`` on standard error and a non-zero exit status (2 for bad input, files
and requests too large for the machine; 1 for any other failure; 130 when interrupted);
``--debug`` or ``FRESNELFIT_DEBUG=1`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import warnings
from pathlib import Path

__all__ = ["main"]

_FORMATS = ("markdown", "csv", "json")
_SUFFIX = {"markdown": ".md", "csv": ".csv", "json": ".json"}


_KINDS = ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere")
_LAYER_COUNT = {"latlong": 1, "cube": 6, "dual_paraboloid": 2, "sphere": 1, "hemisphere": 1}

# The largest Phong exponent the CLI passes on: float32's largest power of two (the maps and
# the lobes are computed in float32).
_MAX_EXPONENT = 2.0**127
# Copies of a map that writing it may hold at once (the host copy, float32 and layout copies,
# per-channel buffers, the codec's), for the memory estimates.
_WRITE_COPIES = 6

_EPILOG = """\
exit status: 0 on success; 2 for bad arguments, bad or unreadable files, and requests too large
for this machine's memory (estimated before anything is allocated; FRESNELFIT_MEMORY_LIMIT=BYTES
sets a lower limit); 1 for any other failure; 130 when interrupted.  Errors are one line
"fresnelfit: error: ..."; pass --debug (or set FRESNELFIT_DEBUG=1) to see the traceback.

Output files are written all or nothing: each goes to a temporary name beside its target and
every one is renamed into place only when all were written, so a failure leaves no new file and
keeps existing ones unchanged.  Writing to a symbolic link writes its target (the link stays);
an existing file keeps its permissions; read-only files are not replaced; convert and prefilter
refuse to overwrite their input (also through links) unless given --force.
"""


def _int_at_least(minimum: int):
    """An argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value

    return parse


_resolution = _int_at_least(1)
_positive_int = _int_at_least(3)  # sample counts: Simpson's rule needs at least 3


def _finite_float(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = _finite_float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _exponent(text: str) -> float:
    """An argparse type: a Phong exponent, > 0 and at most float32's largest power of two."""
    value = _positive_float(text)
    if value > _MAX_EXPONENT:
        raise argparse.ArgumentTypeError(
            f"expected an exponent in (0, 2^127] (the lobes are computed in float32), got {text!r}"
        )
    return value


def _nonfinite_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--nonfinite",
        choices=("raise", "clean"),
        default="raise",
        help="NaN or Inf input pixels: refuse the file (default) or replace them with 0",
    )


def _read_input(args):
    """The input map, read as the flags ask; io's hints are given in the CLI's own terms."""
    from . import io

    try:
        return io.read_envmap(args.input, args.input_layout, nonfinite=args.nonfinite)
    except ValueError as e:
        text = str(e)
        if "pass nonfinite='clean'" not in text:
            raise
        raise ValueError(text.replace("pass nonfinite='clean'", "pass --nonfinite clean")) from e


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fresnelfit",
        description="Differentiable reflection mapping and Fresnel reflectance in JAX.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the full traceback of an error (also FRESNELFIT_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def debug_flag(p: argparse.ArgumentParser) -> None:
        # Also accepted after the command; SUPPRESS keeps a --debug given before it.
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="as above")

    def subcommand(name: str, **kwargs) -> argparse.ArgumentParser:
        p = sub.add_parser(
            name, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs
        )
        debug_flag(p)
        return p

    demo = subcommand("demo", help="run the main job and write its results into a folder")
    demo.add_argument(
        "--out",
        type=Path,
        default=Path("fresnelfit-demo"),
        help="output folder (created if missing; default: ./fresnelfit-demo)",
    )
    demo.add_argument("--samples", type=_positive_int, default=20001, help=argparse.SUPPRESS)

    conv = subcommand(
        "convert", help="convert an environment map into another parameterization or layout"
    )
    conv.add_argument("input", type=Path, help="input file (.exr or .hdr; {face}/{half} for sets)")
    conv.add_argument("output", type=Path, help="output file (.exr, .hdr or .png for a preview)")
    conv.add_argument("--to", dest="kind", choices=_KINDS, help="map kind (default: the input's)")
    conv.add_argument(
        "--resolution",
        type=_resolution,
        metavar="N",
        help="face/image size N (lat-long: N x 2N); default: keep the input's",
    )
    conv.add_argument("--layout", help="output file layout (see fresnelfit.io.LAYOUTS)")
    conv.add_argument("--input-layout", help="input file layout (default: from the file)")
    _nonfinite_flag(conv)
    conv.add_argument(
        "--supersample",
        type=_resolution,
        default=2,
        metavar="K",
        help="K x K lookups per output texel (default 2)",
    )
    conv.add_argument(
        "--exposure", type=_finite_float, help="preview exposure in stops (.png output only)"
    )
    conv.add_argument(
        "--force", action="store_true", help="allow the output to overwrite the input"
    )

    pre = subcommand(
        "prefilter",
        help="prefilter an environment map: Phong, a Phong chain, irradiance or Blinn-Phong",
        description=(
            "Prefilter IN into OUT (any layout fresnelfit.io reads and writes; .png writes a "
            "preview).  --chain writes one file per level (OUT may hold {level}; otherwise "
            "_level<L> is added to its name) and a JSON index of the exponents."
        ),
    )
    pre.add_argument("input", type=Path, help="input file (.exr or .hdr; {face}/{half} for sets)")
    pre.add_argument("output", type=Path, help="output file (.exr, .hdr or .png)")
    what = pre.add_mutually_exclusive_group(required=True)
    what.add_argument("--exponent", type=_exponent, metavar="S", help="Phong exponent")
    what.add_argument("--chain", action="store_true", help="a chain over cmft's exponent ladder")
    what.add_argument("--irradiance", action="store_true", help="irradiance E(n)")
    what.add_argument(
        "--blinn-phong", type=_exponent, metavar="S", help="Blinn-Phong for one --view"
    )
    pre.add_argument(
        "--view",
        type=_finite_float,
        nargs=3,
        metavar=("X", "Y", "Z"),
        help="view direction (surface towards viewer) for --blinn-phong",
    )
    pre.add_argument(
        "--method",
        choices=("auto", "fast", "brute", "sh"),
        default="auto",
        help="Phong/Blinn-Phong: fast or brute; irradiance: sh or brute (default: fast / sh)",
    )
    pre.add_argument(
        "--resolution",
        type=_resolution,
        metavar="N",
        help="output size N (lat-long: N x 2N; a chain's level 0); default: the input's",
    )
    pre.add_argument("--levels", type=_resolution, help="chain levels (default 8)")
    pre.add_argument("--gloss-scale", type=_finite_float, help="chain ladder (default 10)")
    pre.add_argument("--gloss-bias", type=_finite_float, help="chain ladder (default 1)")
    pre.add_argument("--bands", type=_int_at_least(0), help="SH bands for --irradiance (default 2)")
    pre.add_argument("--layout", help="output file layout (see fresnelfit.io.LAYOUTS)")
    pre.add_argument("--input-layout", help="input file layout (default: from the file)")
    _nonfinite_flag(pre)
    pre.add_argument(
        "--exposure", type=_finite_float, help="preview exposure in stops (.png output only)"
    )
    pre.add_argument("--force", action="store_true", help="allow an output to overwrite the input")

    study = subcommand("study", help="accuracy studies")
    study_sub = study.add_subparsers(dest="study", metavar="STUDY", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        debug_flag(p)
        p.add_argument("--format", choices=_FORMATS, default="markdown", help="table format")
        p.add_argument("--plot", type=Path, metavar="PATH", help="also write a plot (.png/.pdf)")
        p.add_argument(
            "--output",
            "-o",
            type=Path,
            metavar="PATH",
            help="write the table here instead of standard output",
        )
        p.add_argument(
            "--samples",
            type=_positive_int,
            default=20001,
            help="angles per smooth piece of [0, 90] degrees (default 20001)",
        )
        p.add_argument(
            "--relative-cut",
            type=float,
            default=85.0,
            metavar="DEG",
            help="largest angle for the relative error (default 85)",
        )

    fr = study_sub.add_parser("fresnel", help="Schlick and improved models vs exact dielectric")
    fr.add_argument(
        "--ior",
        type=float,
        nargs="+",
        default=[1.33, 1.5, 2.4],
        help="refractive indices of the medium (default 1.33 1.5 2.4)",
    )
    fr.add_argument(
        "--sides",
        nargs="+",
        choices=("outside", "inside"),
        default=["outside", "inside"],
        help="which side the light comes from",
    )
    common(fr)

    co = study_sub.add_parser("conductor", help="Schlick and F82-tint vs exact conductor")
    co.add_argument(
        "--nk",
        type=float,
        nargs=2,
        action="append",
        metavar=("ETA", "K"),
        help="a complex IOR eta + i k (repeatable; default: three examples)",
    )
    common(co)
    return parser


# ---- checks before any work ------------------------------------------------------------------


def _check_study_memory(n_samples: int, flag: str = "--samples") -> None:
    from ._validate import check_memory

    # A lower bound: the study holds, per sample of a piece, its angle, the exact and model
    # reflectance, their difference and the relative error (float64 each) at once.
    check_memory(n_samples * 5 * 8, f"a study with {flag} {n_samples}", hint=f"lower {flag}")


def _texels(kind: str, shape: tuple[int, int]) -> int:
    return _LAYER_COUNT[kind] * shape[0] * shape[1]


def _shape_of(kind: str, resolution) -> tuple[int, int]:
    """``(H, W)`` of a ``kind`` map at ``resolution`` (an int N, or ``(H, W)`` for lat-long)."""
    from .envmap import map_class
    from .envmap.convert import _shape

    return _shape(map_class(kind), resolution)


def _resample_bytes(kind: str, shape, channels: int, supersample: int) -> int:
    """A lower bound on resampling into ``kind`` at ``shape`` (as envmap.convert estimates)."""
    texels = _texels(kind, shape)
    return texels * supersample**2 * (3 + channels) * 4 + texels * channels * 4


def _level_shape(shape: tuple[int, int], level: int) -> tuple[int, int]:
    return max(1, shape[0] >> level), max(1, shape[1] >> level)


def _prefilter_bytes(kind: str, src_shape, dst_shape, channels: int, how: str, bands: int) -> int:
    """A lower bound on the working set of one prefiltered map (fresnelfit.prefilter)."""
    s, d = _texels(kind, src_shape), _texels(kind, dst_shape)
    out = d * channels * 4
    if how == "sh":  # the SH basis at every source texel, and at every target texel
        return (s + d) * (bands + 1) ** 2 * 4 + out
    if how == "fast":  # float64 unit directions and solid angles of both grids, the sums
        return (s + d) * 32 + 2 * out
    # brute force: every target's lookup direction, and 256 targets' weights over every source
    return d * (3 + channels) * 4 + out + 256 * s * 4 * 2


def _check_prefilter_memory(args, src, src_shape, how: str, bands: int, n_levels: int) -> None:
    from ._validate import check_memory

    kind, c = src.kind, src.channels
    if args.chain:
        shapes = [_level_shape(src_shape, level) for level in range(n_levels)]
    else:
        shapes = [src_shape if args.resolution is None else _shape_of(kind, args.resolution)]
    work = max(_prefilter_bytes(kind, src_shape, sh, c, how, bands) for sh in shapes)
    outs = [_texels(kind, sh) * c * 4 for sh in shapes]
    total = work + sum(outs) + _WRITE_COPIES * max(outs)
    if args.chain and args.resolution is not None:
        total = max(total, _resample_bytes(kind, src_shape, c, 2))
    size = " x ".join(str(n) for n in shapes[0])
    into = f"a chain of {len(shapes)} levels from {size}" if args.chain else size
    if args.irradiance and how == "sh":
        what, hint = f"SH irradiance with --bands {bands}", "lower --bands (2 is the usual)"
    else:
        what, hint = "prefiltering", "lower --resolution"
    check_memory(total, f"{what} of a {kind} map into {into} texels", hint=hint)


def _outputs(path: Path, kind: str, layout, channels: int, exposure) -> list[Path]:
    """The files writing a ``kind`` map to ``path`` makes (checked: nothing is written)."""
    from . import io
    from ._files import resolve_target

    resolve_target(path)  # a folder, a device, a read-only file: said as such
    if path.suffix.lower() == ".png":
        if layout is not None:
            raise ValueError(f"--layout does not apply to the .png preview {path}")
        return [path]
    if exposure is not None:
        raise ValueError(f"--exposure applies to .png previews only; the output is {path}")
    return io._output_paths(path, kind, layout, channels=channels)[1]


def _guard_inputs(args, outputs: list[Path]) -> list[Path]:
    """The input files of the command; raises if an output is one of them (unless --force)."""
    from . import io
    from ._files import check_not_inputs

    inputs = io._input_paths(args.input, args.input_layout)
    if not args.force:
        check_not_inputs(outputs, inputs)
    return [] if args.force else inputs


# ---- commands ---------------------------------------------------------------------------------


def _run_study(args) -> int:
    from . import study
    from ._files import transaction, write_text_atomic

    _check_study_memory(args.samples)
    if args.study == "fresnel":
        result = study.fresnel_accuracy(
            args.ior,
            sides=args.sides,
            n_samples=args.samples,
            relative_cut_deg=args.relative_cut,
        )
    else:
        kwargs = {} if args.nk is None else {"complex_iors": [tuple(p) for p in args.nk]}
        result = study.conductor_accuracy(
            **kwargs, n_samples=args.samples, relative_cut_deg=args.relative_cut
        )
    text = result.render(args.format)
    written = []
    with transaction():  # the table and the plot: both or neither
        if args.output is not None:
            written.append(write_text_atomic(args.output, text))
        if args.plot is not None:
            written.append(study.plot(result, args.plot))
    if args.output is None:
        sys.stdout.write(text)
    for p in written:
        print(f"wrote {p}", file=sys.stderr)
    return 0


def _convert_map(src, kind: str, resolution: int | None, supersample: int):
    from . import envmap

    cls = envmap.map_class(kind)
    if resolution is None:
        resolution = src.resolution[0]
    return envmap.resample(src, cls, resolution, supersample=supersample)


def _run_convert(args) -> int:
    from ._files import transaction
    from ._validate import check_memory

    src = _read_input(args)
    kind = args.kind or src.kind
    same = kind == src.kind and args.resolution is None
    outputs = _outputs(args.output, kind, args.layout, src.channels, args.exposure)
    protect = _guard_inputs(args, outputs)
    shape = src.resolution if same else _shape_of(kind, args.resolution or src.resolution[0])
    out_bytes = _texels(kind, shape) * src.channels * 4
    need = _WRITE_COPIES * out_bytes
    if not same:
        need += _resample_bytes(kind, shape, src.channels, args.supersample)
    check_memory(
        need,
        f"converting into a {kind} map of {' x '.join(map(str, shape))} texels with "
        f"--supersample {args.supersample}",
        hint="lower --resolution (or --supersample)",
    )
    out = src if same else _convert_map(src, kind, args.resolution, args.supersample)
    with transaction(protect=protect):
        written = _write_map(args.output, out, args.layout, args.exposure)
    for p in written:
        print(f"wrote {p}")
    return 0


def _write_map(path: Path, m, layout, exposure) -> list[Path]:
    from . import io

    if path.suffix.lower() == ".png":
        return [io.write_preview(path, m, exposure=exposure or 0.0)]
    return io.write_envmap(path, m, layout)


def _level_path(path: Path, level: int) -> Path:
    if "{level}" in path.name:
        return path.with_name(path.name.replace("{level}", str(level)))
    return path.with_name(f"{path.stem}_level{level}{path.suffix}")


def _index_path(path: Path) -> Path:
    """The chain's JSON index beside its levels: OUT's name without {level}/{face}/{half}."""
    import re

    stem = re.sub(r"[_\-.]*\{(level|face|half)\}", "", path.stem).strip("_-.")
    return path.with_name(f"{stem or 'chain'}.json")


def _prefilter_method(args) -> str:
    irradiance = args.irradiance
    if irradiance and args.method == "fast":
        raise ValueError("--irradiance takes --method sh or brute (the fast method is Phong's)")
    if not irradiance and args.method == "sh":
        raise ValueError("--method sh is for --irradiance; Phong takes auto, fast or brute")
    if irradiance:
        return "sh" if args.method == "auto" else args.method
    return args.method


def _check_prefilter_args(args) -> None:
    if args.blinn_phong is not None and args.view is None:
        raise ValueError("--blinn-phong needs --view X Y Z")
    if args.view is not None and args.blinn_phong is None:
        raise ValueError("--view is only used with --blinn-phong")
    if args.view is not None and not any(args.view):
        raise ValueError("--view must be a non-zero direction; got 0 0 0")
    chain_only = [
        f for f in ("levels", "gloss_scale", "gloss_bias") if getattr(args, f) is not None
    ]
    if chain_only and not args.chain:
        flags = ", ".join("--" + f.replace("_", "-") for f in chain_only)
        raise ValueError(f"{flags} only apply to --chain")
    if args.bands is not None and not (args.irradiance and args.method in ("auto", "sh")):
        raise ValueError("--bands only applies to --irradiance with the sh method")
    if args.chain:
        scale = 10.0 if args.gloss_scale is None else args.gloss_scale
        bias = 1.0 if args.gloss_bias is None else args.gloss_bias
        if not scale > 0:
            raise ValueError(
                f"--gloss-scale must be > 0 (the exponents must fall from level to level); "
                f"got {scale:g}"
            )
        top = scale + bias  # log2 of level 0's exponent; the last level's is bias
        if not (-126 <= bias and top <= 127):
            raise ValueError(
                f"--gloss-scale {scale:g} and --gloss-bias {bias:g} give exponents from "
                f"2^({scale:g} + {bias:g}) at level 0 down to 2^({bias:g}); they must lie in "
                "[2^-126, 2^127] (float32): adjust --gloss-bias or --gloss-scale"
            )


def _run_prefilter(args) -> int:
    import json

    from tqdm import tqdm

    from . import prefilter
    from ._files import resolve_target, transaction, write_text_atomic

    method = _prefilter_method(args)
    _check_prefilter_args(args)
    bands = 2 if args.bands is None else args.bands
    src = _read_input(args)
    res = args.resolution
    if res is None:
        res = src.resolution if src.kind == "latlong" else src.resolution[0]
    how = method
    if method == "auto":
        how = "fast"
    if args.chain:
        shape = _shape_of(src.kind, res)
        exponents = prefilter.gloss_exponents(
            8 if args.levels is None else args.levels,
            gloss_scale=10.0 if args.gloss_scale is None else args.gloss_scale,
            gloss_bias=1.0 if args.gloss_bias is None else args.gloss_bias,
            size=shape[0],
        )
        level_paths = [_level_path(args.output, level) for level in range(len(exponents))]
        outputs = [
            f
            for p in level_paths
            for f in _outputs(p, src.kind, args.layout, src.channels, args.exposure)
        ]
        index_path = _index_path(args.output)
        resolve_target(index_path)
        outputs.append(index_path)
        protect = _guard_inputs(args, outputs)
        _check_prefilter_memory(args, src, shape, how, bands, len(exponents))
        src_for_chain = src
        if args.resolution is not None:
            from .envmap import resample

            src_for_chain = resample(src, src.kind, res)
        maps = []
        # A context manager: a failure ends the progress line before the error is printed.
        with tqdm(total=len(exponents), desc="prefilter chain", unit="level") as bar:
            for level, exponent in enumerate(exponents):
                lres = prefilter._resolution_of(src_for_chain, level)
                m = prefilter.phong(src_for_chain, exponent, resolution=lres, method=method)
                m.levels[0].block_until_ready()
                maps.append(m)
                bar.update()
        index = {"input": str(args.input), "method": method, "levels": []}
        written: list[Path] = []
        with transaction(protect=protect):  # every level and the index, or nothing
            for level, (path, m) in enumerate(zip(level_paths, maps, strict=True)):
                files = _write_map(path, m, args.layout, args.exposure)
                written.extend(files)
                index["levels"].append(
                    {
                        "level": level,
                        "exponent": exponents[level],
                        "files": [str(f) for f in files],
                    }
                )
            written.append(write_text_atomic(index_path, json.dumps(index, indent=2) + "\n"))
    else:
        src_shape = src.resolution
        outputs = _outputs(args.output, src.kind, args.layout, src.channels, args.exposure)
        protect = _guard_inputs(args, outputs)
        _check_prefilter_memory(args, src, src_shape, how, bands, 1)
        with tqdm(total=2, desc="prefilter", unit="step") as steps:
            if args.irradiance:
                m = prefilter.irradiance(src, method=method, bands=bands, resolution=res)
            elif args.blinn_phong is not None:
                m = prefilter.blinn_phong(
                    src, args.blinn_phong, args.view, resolution=res, method=method
                )
            else:
                m = prefilter.phong(src, args.exponent, resolution=res, method=method)
            m.levels[0].block_until_ready()
            steps.update()
            with transaction(protect=protect):
                written = _write_map(args.output, m, args.layout, args.exposure)
            steps.update()
    for p in written:
        print(f"wrote {p}")
    return 0


def _demo_probe():
    from importlib.resources import as_file, files

    from . import io

    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as probe_path:
        with warnings.catch_warnings():
            # The bundled probe's lossy (DWAB) compression leaves 12 pixels a hair below zero
            # (down to -1.6e-4): known, harmless, and not worth alarming a new user.
            warnings.simplefilter("ignore", io.NegativeRadianceWarning)
            return io.read_envmap(probe_path)


def _demo_envmaps(out: Path, probe) -> list[Path]:
    """The bundled probe in all five parameterizations: previews and one cube-cross EXR."""
    from . import io

    written: list[Path] = []
    folder = out / "envmaps"
    _mkdir(folder)
    sizes = {"latlong": 256, "cube": 128, "dual_paraboloid": 192, "sphere": 256, "hemisphere": 192}
    for kind, res in sizes.items():
        m = _convert_map(probe, kind, res, 2)
        written.append(io.write_preview(folder / f"courtyard_{kind}.png", m))
        if kind == "cube":
            written.extend(io.write_envmap(folder / "courtyard_cube_vcross.exr", m, "cube_vcross"))
    return written


def _demo_prefilter(out: Path, probe) -> list[Path]:
    """The probe as a 6 x 64^2 cube, Phong-prefiltered (s = 256, 32, 4) and as irradiance
    (shown as lat-long previews, which read more easily than crosses)."""
    from . import envmap, io, prefilter

    folder = out / "prefilter"
    _mkdir(folder)
    cube = envmap.resample(probe, "cube", 64, supersample=4)
    maps = {"mirror": cube}
    for s in (256.0, 32.0, 4.0):
        maps[f"phong{int(s)}"] = prefilter.phong(cube, s)
    maps["irradiance"] = prefilter.irradiance(cube)
    written = []
    for name, m in maps.items():
        # Irradiance is pi times brighter than the radiance around it: show E / pi.
        scale = 1 / math.pi if name == "irradiance" else 1.0
        view = envmap.resample(m, "latlong", (128, 256))
        view = envmap.LatLong(view.levels[0][0] * scale)
        written.append(io.write_preview(folder / f"courtyard_{name}.png", view))
    return written


def _demo_render(out: Path) -> list[Path]:
    """A synthetic room baked from a reflector's centre into a cube map and a dual-paraboloid
    map by the JAX rasterizer (render to texture), with previews and the cube as EXR."""
    import data_synth

    from . import io, render

    folder = out / "render"
    _mkdir(folder)
    room = data_synth.room(tessellation=8)
    centre = (0.5, -0.5, 0.3)
    cube = render.render_cube(room.scene, centre, 128)
    paraboloid = render.render_dual_paraboloid(room.scene, centre, 128)
    return [
        io.write_preview(folder / "room_cube.png", cube),
        io.write_preview(folder / "room_dual_paraboloid.png", paraboloid),
        *io.write_envmap(folder / "room_cube_vcross.exr", cube, "cube_vcross"),
    ]


# Folders the running command made (removed again, when still empty, if it fails).
_MADE_DIRS: list[Path] = []


def _mkdir(folder: Path) -> None:
    """Make ``folder`` and any missing parents, remembering which ones this command made."""
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    _MADE_DIRS.extend(reversed(missing))


def _remove_made_dirs() -> None:
    for d in reversed(_MADE_DIRS):
        with contextlib.suppress(OSError):
            d.rmdir()  # only if empty: never removes anything that was there
    _MADE_DIRS.clear()


def _run_demo(args) -> int:
    from tqdm import tqdm

    from . import study
    from ._files import transaction, write_text_atomic

    _check_study_memory(args.samples)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} exists and is not a folder")
    _mkdir(out)
    written: list[Path] = []
    # The progress bar is a context manager: a failure ends its line before the error line.
    with (
        tqdm(total=7, desc="fresnelfit demo", unit="step", file=sys.stderr) as steps,
        transaction(),  # every result file, or none
    ):
        dielectric = study.fresnel_accuracy(n_samples=args.samples)
        steps.update()
        conductors = study.conductor_accuracy(n_samples=args.samples)
        steps.update()
        for name, result in (("fresnel", dielectric), ("conductor", conductors)):
            for fmt in _FORMATS:
                written.append(
                    write_text_atomic(out / f"{name}_accuracy{_SUFFIX[fmt]}", result.render(fmt))
                )
        steps.update()
        written.append(study.plot(dielectric, out / "fresnel_accuracy.png"))
        written.append(study.plot(conductors, out / "conductor_accuracy.png"))
        steps.update()
        probe = _demo_probe()
        written.extend(_demo_envmaps(out, probe))
        steps.update()
        written.extend(_demo_prefilter(out, probe))
        steps.update()
        written.extend(_demo_render(out))
        steps.update()
    print(dielectric.to_markdown())
    print("Files:")
    for p in written:
        print(f"  {p}")
    print(f"fresnelfit demo: results written to {out.resolve()}")
    return 0


def _one_line(err: BaseException) -> str:
    """The error as one line: its message, or for unexpected kinds its type and first line."""
    text = str(err).strip()
    if isinstance(err, ValueError | TypeError | OSError):
        return " ".join(text.split()) or type(err).__name__
    if isinstance(err, MemoryError):
        first = text.splitlines()[0] if text else ""
        return f"out of memory{f': {first}' if first else ''}"
    first = text.splitlines()[0].strip() if text else ""
    return f"{type(err).__name__}{f': {first}' if first else ''}"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line each, ``fresnelfit: warning: ...`` (no source line)."""
    text = " ".join(str(message).split())
    print(f"fresnelfit: warning: {text}", file=sys.stderr if file is None else file)


def _dispatch(args) -> int:
    if args.command == "demo":
        return _run_demo(args)
    if args.command == "convert":
        return _run_convert(args)
    if args.command == "prefilter":
        return _run_prefilter(args)
    return _run_study(args)


def main(argv: list[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from . import __version__

        print(__version__)
        return 0
    if args.command is None:
        parser.print_help()
        return 2
    debug = args.debug or os.environ.get("FRESNELFIT_DEBUG", "") not in ("", "0")
    hint = "" if debug else " (--debug or FRESNELFIT_DEBUG=1 shows the traceback)"
    _MADE_DIRS.clear()
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return _dispatch(args)
    except KeyboardInterrupt:
        _remove_made_dirs()
        if debug:
            raise
        print("fresnelfit: interrupted; nothing was written", file=sys.stderr)
        return 130
    except Exception as err:
        _remove_made_dirs()
        if debug:
            raise
        expected = isinstance(err, ValueError | TypeError | OSError)
        print(f"fresnelfit: error: {_one_line(err)}{'' if expected else hint}", file=sys.stderr)
        return 2 if expected else 1
    finally:
        _MADE_DIRS.clear()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
