"""The ``fresnelfit`` command line.

``fresnelfit demo`` runs the main job; ``fresnelfit study ...`` runs one accuracy study;
``fit`` fits a material to a dataset folder (:mod:`fresnelfit.io.dataset`);
``convert`` and ``prefilter`` work on environment-map files; ``crosscheck`` compares the JAX
results with the OpenGL reference (exit status 1 when a check fails).  Heavy imports (JAX,
matplotlib) happen inside the commands so that ``--help`` is instant.

Every command writes its files all or nothing (:func:`fresnelfit._files.transaction`): they go
to temporary names and are renamed into place only when every one of them was written, so a
failure leaves no new file and every existing one as it was.  ``convert`` and ``prefilter``
refuse to overwrite their input unless given ``--force``.  Every failure ends in one line
``fresnelfit: error: ...`` on standard error and a non-zero exit status (2 for bad input, files
and requests too large for the machine; 1 for any other failure; 130 when interrupted);
``--debug`` or ``FRESNELFIT_DEBUG=1`` shows the traceback instead.  A standard output closed
by its reader (``| head``) ends the output quietly (:mod:`~fresnelfit.cli._streams`): the
command's files are written and its exit status is its own.

This module holds the parser and :func:`main`; each command lives in its own module
(:mod:`~fresnelfit.cli.convert`, :mod:`~fresnelfit.cli.crosscheck`, :mod:`~fresnelfit.cli.fit`,
:mod:`~fresnelfit.cli.prefilter`, :mod:`~fresnelfit.cli.study`,
:mod:`~fresnelfit.cli.demo`), and the helpers they share in ``fresnelfit.cli._common``.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import warnings
from pathlib import Path

from ..lighting import MAX_BANDS
from ..prefilter import MAX_EXPONENT
from ._common import _FORMATS, _MADE_DIRS, _remove_made_dirs
from ._streams import quiet_when_closed
from .convert import _run_convert
from .crosscheck import _run_crosscheck
from .demo import _run_demo
from .fit import _run_fit
from .prefilter import _run_prefilter
from .study import _run_study

__all__ = ["main"]

_KINDS = ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere")


_EPILOG = """\
exit status: 0 on success; 2 for bad arguments, bad or unreadable files, and requests too large
for this machine's memory (estimated before anything is allocated; FRESNELFIT_MEMORY_LIMIT=BYTES
sets a lower limit); 1 for any other failure; 130 when interrupted.  Errors are one line
"fresnelfit: error: ..."; pass --debug (or set FRESNELFIT_DEBUG=1) to see the traceback.

Output files are written all or nothing: each goes to a temporary name beside its target and
every one is renamed into place only when all were written, so a failure leaves no new file and
keeps existing ones unchanged.  Writing to a symbolic link writes its target (the link stays),
except another user's link in a sticky folder anyone may write to (/tmp: the kernel's
fs.protected_symlinks rule); another user's file in a sticky folder is not replaced either; an
existing file keeps its permissions; read-only files are not replaced; convert and prefilter
refuse to overwrite their input (also through links) unless given --force.  fit never writes
over a file of its dataset, never through a link that leads out of --out, and never into an
output folder reached through a link the dataset holds, also one made while it fits (the
folder is made before fitting and written through its open descriptor: a dataset from
elsewhere cannot make it write outside the folder you chose).  A standard output closed by its
reader (| head) ends the output quietly.
"""


def _int_at_least(minimum: int, maximum: int | None = None):
    """An argparse type: an integer >= ``minimum`` (and <= ``maximum``: the library's own limit,
    so that the command line accepts what the library does)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            want = f">= {minimum}" if maximum is None else f"from {minimum} to {maximum}"
            raise argparse.ArgumentTypeError(f"expected an integer {want}, got {value}")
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
    """An argparse type: a Phong exponent in ``(0, prefilter.MAX_EXPONENT]``, the range the
    prefilters (and their accuracy guarantee) take."""
    value = _positive_float(text)
    if value > MAX_EXPONENT:
        raise argparse.ArgumentTypeError(
            f"expected an exponent in (0, {MAX_EXPONENT:g}] (prefilter.MAX_EXPONENT), got {text!r}"
        )
    return value


def _nonfinite_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--nonfinite",
        choices=("raise", "clean"),
        default="raise",
        help="NaN or Inf input pixels: refuse the file (default) or replace them with 0",
    )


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
    demo.add_argument(
        "--probe",
        type=Path,
        default=None,
        help="environment map file (.exr or .hdr) to render and fit under (default: the "
        "bundled Courtyard probe)",
    )
    demo.add_argument(
        "--object",
        choices=("sphere", "torus", "both"),
        default="both",
        help="what to render and fit (default: both)",
    )
    demo.add_argument("--ior", type=_finite_float, default=1.6, help="true IOR (default 1.6)")
    demo.add_argument(
        "--exponent", type=_finite_float, default=40.0, help="true Phong exponent (default 40)"
    )
    demo.add_argument("--kd", type=_finite_float, default=0.35, help="true albedo (default 0.35)")
    demo.add_argument(
        "--resolution", type=_resolution, default=96, help="rendered view size N x N (default 96)"
    )
    demo.add_argument("--samples", type=_positive_int, default=20001, help=argparse.SUPPRESS)

    cross = subcommand(
        "crosscheck",
        help="compare every JAX result that has an OpenGL counterpart against it (needs EGL)",
    )
    cross.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the GL, JAX and difference images of failed checks (default: none)",
    )

    fitp = subcommand(
        "fit",
        help="fit a material (IOR or R0, exponent, albedo) to a dataset's images",
        description="Fit a material to the images of a dataset folder (fresnelfit.io.dataset: "
        "scene.json, EXR views, the environment map) and write report.json and PNG images of "
        "the observed, fitted and residual images (report.json's start: where the fit began and "
        "what it kept fixed).  Exit status 1 when the fit does not converge.",
    )
    fitp.add_argument("dataset", type=Path, help="dataset folder (holding scene.json)")
    fitp.add_argument(
        "--free",
        default="ior,exponent,kd",
        help="parameters to fit, comma-separated, from ior, r0, exponent, kd, ks "
        "(default: ior,exponent,kd; ior and r0 name the same one)",
    )
    fitp.add_argument(
        "--model",
        choices=("dielectric", "schlick"),
        default="dielectric",
        help="the Fresnel model fitted, by its name in fresnelfit.fresnel.MODELS: the exact "
        "dielectric (IOR) or Schlick's (R0); default dielectric",
    )
    fitp.add_argument(
        "--guess",
        default=None,
        metavar="NAME=VALUE,...",
        help="starting values (default: the dataset's guess, else ior 1.5, exponent 30, kd 0.5, "
        "ks 1); what --free does not name stays at its start value",
    )
    fitp.add_argument(
        "--max-steps", type=_resolution, default=100, help="iterations at most (default 100)"
    )
    fitp.add_argument("--out", type=Path, default=None, help="output folder (default: DATASET/fit)")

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
    pre.add_argument(
        "--bands",
        type=_int_at_least(0, MAX_BANDS),
        help=f"SH bands for --irradiance, 0 to {MAX_BANDS} (default 2)",
    )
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
        metavar=("N", "K"),
        help="a metal's complex IOR n + i k (repeatable; default: three examples)",
    )
    common(co)
    return parser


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
    if args.command == "crosscheck":
        return _run_crosscheck(args)
    if args.command == "fit":
        return _run_fit(args)
    if args.command == "prefilter":
        return _run_prefilter(args)
    return _run_study(args)


def main(argv: list[str] | None = None) -> int:
    with quiet_when_closed():  # `fresnelfit ... | head`: a closed pipe ends the output
        parser = _build_parser()
        args = parser.parse_args(argv)
        if args.version:
            from .. import __version__

            print(__version__)
            return 0
        if args.command is None:
            parser.print_help()
            return 2
        return _run(args)


def _run(args) -> int:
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


def console() -> int:
    """The ``fresnelfit`` console script and ``python -m fresnelfit``: :func:`main`, after
    which an interrupt no longer breaks the interpreter's shutdown (JAX's exit handlers would
    otherwise print a traceback for a Ctrl-C that comes once the results are written)."""
    try:
        return main()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
