"""The ``fresnelfit`` command line.

``fresnelfit demo`` runs the main job; ``fresnelfit study ...`` runs one accuracy study.  Heavy
imports (JAX, matplotlib) happen inside the commands so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]

_FORMATS = ("markdown", "csv", "json")
_SUFFIX = {"markdown": ".md", "csv": ".csv", "json": ".json"}


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 3:
        raise argparse.ArgumentTypeError(f"expected an integer >= 3, got {value}")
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


def _run_demo(args) -> int:
    from tqdm import tqdm

    from . import study
    from ._files import write_text_atomic

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    steps = tqdm(total=4, desc="fresnelfit demo", unit="step", file=sys.stderr)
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
        return _run_study(args)
    except (ValueError, TypeError, OSError) as err:
        print(f"fresnelfit: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
