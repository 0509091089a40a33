"""``fresnelfit study fresnel`` and ``fresnelfit study conductor``: one accuracy study, as a
table (and optionally a plot)."""

from __future__ import annotations

import sys

from ._common import _check_outputs, _check_study_memory

# ---- commands ---------------------------------------------------------------------------------


def _run_study(args) -> int:
    from .. import studies as study
    from .._files import transaction, write_text_atomic

    _check_study_memory(args.samples)
    _check_outputs(args.output, args.plot)  # before the study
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
