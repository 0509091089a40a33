"""``python -m data_synth make --out DIR --n 100 --seed 0 [--renderer jax|gl] [--noise 0.01] ...``:
a collection of synthetic fitting datasets (:mod:`data_synth.make`), each readable by
``fresnelfit fit``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import environments
from .make import _OBJECTS, make


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m data_synth", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    mk = sub.add_parser("make", help="draw, render and write N samples (resumes an earlier run)")
    mk.add_argument("--out", type=Path, required=True, help="output folder")
    mk.add_argument("--n", type=int, default=10, help="number of samples (default 10)")
    mk.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    mk.add_argument("--renderer", choices=("jax", "gl"), default="jax")
    mk.add_argument("--noise", type=float, default=0.0, help="noise / mean pixel (default 0)")
    mk.add_argument("--resolution", type=int, default=64, help="view size N x N (default 64)")
    mk.add_argument("--views", type=int, default=1, help="views per sample (default 1)")
    mk.add_argument("--cube", type=int, default=16, help="environment cube face size")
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
    except (ValueError, OSError) as err:
        print(f"data_synth: error: {err}", file=sys.stderr)
        return 2
    print(f"data_synth: {args.n} samples in {args.out.resolve()}; manifest {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
