"""``fresnelfit convert``: an environment map into another parameterization, size or layout."""

from __future__ import annotations

from ._common import (
    _WRITE_COPIES,
    _convert_map,
    _guard_inputs,
    _outputs,
    _read_input,
    _resample_bytes,
    _shape_of,
    _texels,
    _write_map,
)


def _run_convert(args) -> int:
    from .._files import transaction
    from .._validate import check_memory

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
