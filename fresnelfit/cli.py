"""The ``fresnelfit`` command line.

``fresnelfit demo`` runs the main job; ``fresnelfit study ...`` runs one accuracy study.  Heavy
imports (JAX, matplotlib) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

__all__ = ["main"]

_FORMATS = ("markdown", "csv", "json")
_SUFFIX = {"markdown": ".md", "csv": ".csv", "json": ".json"}


_KINDS = ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere")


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


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fresnelfit",
        description="Differentiable reflection mapping and Fresnel reflectance in JAX.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser("demo", help="run the main job and write its results into a folder")
    demo.add_argument(
        "--out",
        type=Path,
        default=Path("fresnelfit-demo"),
        help="output folder (created if missing; default: ./fresnelfit-demo)",
    )
    demo.add_argument("--samples", type=_positive_int, default=20001, help=argparse.SUPPRESS)

    conv = sub.add_parser(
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
    conv.add_argument(
        "--supersample",
        type=_resolution,
        default=2,
        metavar="K",
        help="K x K lookups per output texel (default 2)",
    )
    conv.add_argument("--exposure", type=float, default=0.0, help="preview exposure in stops")

    pre = sub.add_parser(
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
    what.add_argument("--exponent", type=_positive_float, metavar="S", help="Phong exponent")
    what.add_argument("--chain", action="store_true", help="a chain over cmft's exponent ladder")
    what.add_argument("--irradiance", action="store_true", help="irradiance E(n)")
    what.add_argument(
        "--blinn-phong", type=_positive_float, metavar="S", help="Blinn-Phong for one --view"
    )
    pre.add_argument(
        "--view",
        type=float,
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
    pre.add_argument("--levels", type=_resolution, default=8, help="chain levels (default 8)")
    pre.add_argument("--gloss-scale", type=float, default=10.0, help="chain ladder (default 10)")
    pre.add_argument("--gloss-bias", type=float, default=1.0, help="chain ladder (default 1)")
    pre.add_argument("--bands", type=_int_at_least(0), default=2, help="SH bands (default 2)")
    pre.add_argument("--layout", help="output file layout (see fresnelfit.io.LAYOUTS)")
    pre.add_argument("--input-layout", help="input file layout (default: from the file)")
    pre.add_argument("--exposure", type=float, default=0.0, help="preview exposure in stops")

    study = sub.add_parser("study", help="accuracy studies")
    study_sub = study.add_subparsers(dest="study", metavar="STUDY", required=True)

    def common(p: argparse.ArgumentParser) -> None:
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


def _run_study(args) -> int:
    from . import study
    from ._files import write_text_atomic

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
    if args.output is not None:
        write_text_atomic(args.output, text)
        print(f"wrote {args.output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    if args.plot is not None:
        study.plot(result, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    return 0


def _convert_map(src, kind: str, resolution: int | None, supersample: int):
    from . import envmap

    cls = envmap.map_class(kind)
    if resolution is None:
        resolution = src.resolution[0]
    return envmap.resample(src, cls, resolution, supersample=supersample)


def _run_convert(args) -> int:
    from . import io

    src = io.read_envmap(args.input, args.input_layout)
    kind = args.kind or src.kind
    out = (
        src
        if kind == src.kind and args.resolution is None
        else _convert_map(src, kind, args.resolution, args.supersample)
    )
    for p in _write_map(args.output, out, args.layout, args.exposure):
        print(f"wrote {p}")
    return 0


def _write_map(path: Path, m, layout, exposure: float) -> list[Path]:
    from . import io

    if path.suffix.lower() == ".png":
        return [io.write_preview(path, m, exposure=exposure)]
    return io.write_envmap(path, m, layout)


def _level_path(path: Path, level: int) -> Path:
    if "{level}" in path.name:
        return path.with_name(path.name.replace("{level}", str(level)))
    return path.with_name(f"{path.stem}_level{level}{path.suffix}")


def _prefilter_method(args) -> str:
    irradiance = args.irradiance
    if irradiance and args.method == "fast":
        raise ValueError("--irradiance takes --method sh or brute (the fast method is Phong's)")
    if not irradiance and args.method == "sh":
        raise ValueError("--method sh is for --irradiance; Phong takes auto, fast or brute")
    if irradiance:
        return "sh" if args.method == "auto" else args.method
    return args.method


def _run_prefilter(args) -> int:
    import json

    from tqdm import tqdm

    from . import io, prefilter
    from ._files import write_text_atomic

    method = _prefilter_method(args)
    if args.blinn_phong is not None and args.view is None:
        raise ValueError("--blinn-phong needs --view X Y Z")
    if args.view is not None and args.blinn_phong is None:
        raise ValueError("--view is only used with --blinn-phong")
    src = io.read_envmap(args.input, args.input_layout)
    res = args.resolution
    if res is None:
        res = src.resolution if src.kind == "latlong" else src.resolution[0]
    if args.chain:
        src_for_chain = src
        if args.resolution is not None:
            from .envmap import resample

            src_for_chain = resample(src, src.kind, res)
        exponents = prefilter.gloss_exponents(
            args.levels,
            gloss_scale=args.gloss_scale,
            gloss_bias=args.gloss_bias,
            size=src_for_chain.resolution[0],
        )
        written: list[Path] = []
        index = {"input": str(args.input), "method": method, "levels": []}
        for level in tqdm(range(len(exponents)), desc="prefilter chain", unit="level"):
            lres = prefilter._resolution_of(src_for_chain, level)
            m = prefilter.phong(src_for_chain, exponents[level], resolution=lres, method=method)
            files = _write_map(_level_path(args.output, level), m, args.layout, args.exposure)
            written.extend(files)
            index["levels"].append(
                {"level": level, "exponent": exponents[level], "files": [str(f) for f in files]}
            )
        written.append(
            write_text_atomic(
                args.output.with_name(
                    args.output.stem.replace("{level}", "").strip("_-.") + ".json"
                ),
                json.dumps(index, indent=2) + "\n",
            )
        )
    else:
        steps = tqdm(total=2, desc="prefilter", unit="step")
        if args.irradiance:
            m = prefilter.irradiance(src, method=method, bands=args.bands, resolution=res)
        elif args.blinn_phong is not None:
            m = prefilter.blinn_phong(
                src, args.blinn_phong, args.view, resolution=res, method=method
            )
        else:
            m = prefilter.phong(src, args.exponent, resolution=res, method=method)
        m.levels[0].block_until_ready()
        steps.update()
        written = _write_map(args.output, m, args.layout, args.exposure)
        steps.update()
        steps.close()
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
    folder.mkdir(exist_ok=True)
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
    folder.mkdir(exist_ok=True)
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
    folder.mkdir(exist_ok=True)
    room = data_synth.room(tessellation=8)
    centre = (0.5, -0.5, 0.3)
    cube = render.render_cube(room.scene, centre, 128)
    paraboloid = render.render_dual_paraboloid(room.scene, centre, 128)
    return [
        io.write_preview(folder / "room_cube.png", cube),
        io.write_preview(folder / "room_dual_paraboloid.png", paraboloid),
        *io.write_envmap(folder / "room_cube_vcross.exr", cube, "cube_vcross"),
    ]


def _run_demo(args) -> int:
    from tqdm import tqdm

    from . import study
    from ._files import write_text_atomic

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    steps = tqdm(total=7, desc="fresnelfit demo", unit="step", file=sys.stderr)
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
    steps.close()
    print(dielectric.to_markdown())
    print("Files:")
    for p in written:
        print(f"  {p}")
    print(f"fresnelfit demo: results written to {out.resolve()}")
    return 0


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
    try:
        if args.command == "demo":
            return _run_demo(args)
        if args.command == "convert":
            return _run_convert(args)
        if args.command == "prefilter":
            return _run_prefilter(args)
        return _run_study(args)
    except (ValueError, TypeError, OSError) as err:
        print(f"fresnelfit: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
