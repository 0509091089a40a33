"""The ``fresnelfit`` command line.

``fresnelfit demo`` runs the main job; ``fresnelfit study ...`` runs one accuracy study.  Heavy
imports (JAX, matplotlib) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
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
    if args.output.suffix.lower() == ".png":
        written = [io.write_preview(args.output, out, exposure=args.exposure)]
    else:
        written = io.write_envmap(args.output, out, args.layout)
    for p in written:
        print(f"wrote {p}")
    return 0


def _demo_envmaps(out: Path) -> list[Path]:
    """The bundled probe in all five parameterizations: previews and one cube-cross EXR."""
    from importlib.resources import as_file, files

    from . import io

    written: list[Path] = []
    with as_file(files("fresnelfit").joinpath("data/courtyard.exr")) as probe_path:
        with warnings.catch_warnings():
            # The bundled probe's lossy (DWAB) compression leaves 12 pixels a hair below zero
            # (down to -1.6e-4): known, harmless, and not worth alarming a new user.
            warnings.simplefilter("ignore", io.NegativeRadianceWarning)
            probe = io.read_envmap(probe_path)
    folder = out / "envmaps"
    folder.mkdir(exist_ok=True)
    sizes = {"latlong": 256, "cube": 128, "dual_paraboloid": 192, "sphere": 256, "hemisphere": 192}
    for kind, res in sizes.items():
        m = _convert_map(probe, kind, res, 2)
        written.append(io.write_preview(folder / f"courtyard_{kind}.png", m))
        if kind == "cube":
            written.extend(io.write_envmap(folder / "courtyard_cube_vcross.exr", m, "cube_vcross"))
    return written


def _run_demo(args) -> int:
    from tqdm import tqdm

    from . import study
    from ._files import write_text_atomic

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    steps = tqdm(total=5, desc="fresnelfit demo", unit="step", file=sys.stderr)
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
    written.extend(_demo_envmaps(out))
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
        return _run_study(args)
    except (ValueError, TypeError, OSError) as err:
        print(f"fresnelfit: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
