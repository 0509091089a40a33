"""``fresnelfit prefilter``: Phong, a Phong chain (one file per level and a JSON index),
irradiance or Blinn-Phong, with the argument and memory checks made before any work."""

from __future__ import annotations

from pathlib import Path

from ._common import (
    _WRITE_COPIES,
    _guard_inputs,
    _outputs,
    _read_input,
    _resample_bytes,
    _shape_of,
    _texels,
    _write_map,
)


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
    from .._validate import check_memory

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

    from .. import prefilter
    from .._files import resolve_target, transaction, write_text_atomic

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
            from ..envmap import resample

            src_for_chain = resample(src, src.kind, res)
        maps = []
        # A context manager: a failure ends the progress line before the error is printed.
        with tqdm(total=len(exponents), desc="prefilter chain", unit="level") as bar:
            for level, exponent in enumerate(exponents):
                lres = prefilter.level_size(src_for_chain, level)
                m = prefilter.phong(src_for_chain, exponent, size=lres, method=method)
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
                m = prefilter.irradiance(src, method=method, bands=bands, size=res)
            elif args.blinn_phong is not None:
                m = prefilter.blinn_phong(src, args.blinn_phong, args.view, size=res, method=method)
            else:
                m = prefilter.phong(src, args.exponent, size=res, method=method)
            m.levels[0].block_until_ready()
            steps.update()
            with transaction(protect=protect):
                written = _write_map(args.output, m, args.layout, args.exposure)
            steps.update()
    for p in written:
        print(f"wrote {p}")
    return 0
