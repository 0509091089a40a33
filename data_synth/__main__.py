"""``python -m data_synth make --out DIR --n 100 --seed 0 [--renderer jax|gl] [--noise 0.01] ...``:
a collection of synthetic fitting datasets (:mod:`data_synth.make`), each readable by
``fresnelfit fit``.

A bad option, or a folder this run may not continue (other settings than the collection's, an
``--n`` below its samples, a damaged manifest, another run writing it), exits with status 2 and
``data_synth: error: ...``; only ``--n`` may change (grow) when a run resumes.  An interrupt
(Ctrl-C) exits with status 130 and one line; the samples written are kept, and a run with the
same options resumes."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from fresnelfit.io import dataset

from . import environments
from .make import _OBJECTS, _SAMPLE, _SIZES, MAX_N, MAX_SEED, ArgumentError, _is_file, make


def main(argv=None) -> int:
    size = {name: f"{lo} to {hi}" for name, lo, hi in _SIZES}
    p = argparse.ArgumentParser(prog="python -m data_synth", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    mk = sub.add_parser(
        "make",
        help="draw, render and write N samples (resumes an earlier run with the same settings; "
        "only --n may change, and only grow)",
    )
    mk.add_argument("--out", type=Path, required=True, help="output folder")
    mk.add_argument(
        "--n", type=int, default=10, help=f"number of samples, 1 to {MAX_N} (default 10)"
    )
    mk.add_argument("--seed", type=int, default=0, help=f"random seed, 0 to {MAX_SEED} (default 0)")
    mk.add_argument("--renderer", choices=("jax", "gl"), default="jax")
    mk.add_argument("--noise", type=float, default=0.0, help="noise / mean pixel, >= 0 (default 0)")
    mk.add_argument(
        "--resolution",
        type=int,
        default=64,
        help=f"view size N x N, {size['resolution']} (default 64)",
    )
    mk.add_argument(
        "--views", type=int, default=1, help=f"views per sample, {size['views']} (default 1)"
    )
    mk.add_argument(
        "--cube",
        type=int,
        default=16,
        help=f"environment cube face size, {size['cube']} (default 16)",
    )
    mk.add_argument(
        "--environments",
        default=",".join(environments.KINDS),
        help=f"comma-separated, from {', '.join(environments.KINDS)} (default: all)",
    )
    mk.add_argument(
        "--objects",
        default=",".join(_OBJECTS),
        help="comma-separated: sphere, torus (default both)",
    )
    args = p.parse_args(argv)
    try:
        path = make(
            args.out,
            args.n,
            args.seed,
            renderer=args.renderer,
            noise=args.noise,
            resolution=args.resolution,
            views=args.views,
            cube=args.cube,
            environments_=tuple(e for e in args.environments.split(",") if e),
            objects=tuple(o for o in args.objects.split(",") if o),
        )
    except ArgumentError as err:  # named as the option that gave it
        got = ",".join(err.got) if isinstance(err.got, tuple) else repr(err.got)
        print(f"data_synth: error: --{err.name} must be {err.expected}; got {got}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as err:
        print(f"data_synth: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # make has removed its temporaries
        print(
            f"data_synth: interrupted; the {_complete(args.out)} samples written are kept (run "
            "again to resume)",
            file=sys.stderr,
        )
        return 130
    print(f"data_synth: {args.n} samples in {args.out.resolve()}; manifest {path}")
    return 0


def _complete(out: Path) -> int:
    """How many complete sample folders ``out`` holds."""
    try:
        with os.scandir(out) as it:
            names = [e.name for e in it if _SAMPLE.fullmatch(e.name) and not e.is_symlink()]
    except OSError:
        return 0
    return sum(_is_file(out / name / dataset.SCENE) for name in names)


if __name__ == "__main__":
    try:
        code = main()
    finally:
        # A Ctrl-C from here on would only break the interpreter's shutdown (JAX's exit
        # handlers print a traceback for it): what was written is complete.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if code == 130:
        # Interrupted, perhaps while XLA compiles on its own thread: the interpreter's shutdown
        # would then crash (SIGSEGV, "pure virtual method called") instead of exiting 130.
        # Nothing is left to do but leave (make removed its temporaries).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
