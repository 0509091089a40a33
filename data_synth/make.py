"""Synthetic fitting datasets in bulk: ``python -m data_synth make --out DIR --n 100 --seed 0``.

Sample ``i`` is drawn from ``jax.random.fold_in(PRNGKey(seed), i)`` alone, so the same seed
gives the same dataset byte for byte, and a run that is interrupted (or extended with a larger
``--n``) resumes where it stopped: each sample is a :mod:`fresnelfit.io.dataset` folder
``sample_NNNNN`` written under a temporary name and renamed when complete, and existing samples
are kept.  ``manifest.json`` (format ``fresnelfit-dataset-collection``, version 1) lists every
sample with what was drawn for it, the settings (seed, renderer, noise, resolution, views,
cube, environments, objects) and the distributions.

What is drawn per sample (:data:`DISTRIBUTIONS`): an environment (:mod:`data_synth.environments`,
uniformly among those asked for) as a ``6 x cube^2`` cube map, an object (a sphere or a torus),
a coated material with exact Fresnel (IOR uniform in [1.3, 2.5], Phong exponent log-uniform in
[10, 300], kd uniform in [0.1, 0.7], ks 1), and ``views`` cameras orbiting the object (azimuth
uniform, elevation uniform in [0.1, 0.6] rad, distance 2.8 for the sphere and 3.2 for the
torus).  Rendered by fresnelfit's JAX rasterizer (exact Phong sums) or by the GL reference
(``renderer="gl"``: GL shades the specular term from the prefiltered chain, so the scene says
``"specular": "chain"`` and a fit uses the same), with optional Gaussian noise of ``noise``
times the mean covered pixel value.  Each view gets a mask of the pixels the object covers
fully, and each sample records the settings that drew it in ``data_synth.json``.

Arguments (:class:`ArgumentError`, a ``ValueError`` naming the argument, otherwise): ``n`` an
integer in [1, 100000] (sample folders have five digits), ``seed`` an integer in
[0, 2**32 - 1] (``PRNGKey`` keeps 32 bits outside JAX's 64-bit mode: a larger seed would
silently repeat a smaller one's samples), ``noise`` a number in [0, 1000] (times the mean
pixel: more is no image, and float32 pixels overflow), ``resolution`` in
[8, 4096] (below 8 a torus may cover no pixel fully, and the noise has no scale), ``views`` in
[1, 1000], ``cube`` in [1, 512].

Resuming (:class:`CollectionError`, a ``ValueError``, when refused).  A run records its settings
before it writes a sample (``.data_synth.settings.json`` until the manifest exists, then the
manifest; a record left by a run that wrote no sample is replaced), and a later run in the
same folder must use the same seed, renderer, noise, resolution, views, cube, environments and
objects (in the same order): a run with other
settings is refused, naming each setting with the collection's value and the one asked for.
Only ``n`` may change, and only grow (the run then extends the collection); an ``n`` smaller
than the samples already there is refused (remove the extra ``sample_NNNNN`` folders, or keep
``n``).  The manifest's entries must be what the settings draw, so an edited or damaged
manifest (not JSON, wrong types, other truths) is refused with what is wrong, never rewritten.
So must every sample kept, with or without a manifest: a sample folder that is a symbolic link
(or holds one), is not complete, or whose ``scene.json`` (truth, object, views, specular) or
``data_synth.json`` (samples by a data_synth older than this record have none) differs from
what this run draws for it is refused, naming it and the fields that differ.

Concurrency and temporaries.  A run holds an exclusive lock (``flock``) on the empty file
``.data_synth.lock`` in the folder for as long as it writes, so a second run on the same folder
is refused at once.  Everything a run writes goes first into its own temporary folder
``.data_synth.tmp.*`` and is renamed into place when complete; a run that is killed leaves that
folder behind, and the next run (holding the lock, so no other run is alive) removes every
``.data_synth.tmp.*`` folder it finds, and nothing else.  An interrupted run (Ctrl-C) removes
its own before the ``KeyboardInterrupt`` leaves :func:`make`; the samples written are kept.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import os
import re
import shutil
import signal
import stat
import sys
import tempfile
import threading
from pathlib import Path

import jax

from fresnelfit.io import dataset

from . import datasets, environments

__all__ = ["DISTRIBUTIONS", "MANIFEST", "ArgumentError", "CollectionError", "make"]

MANIFEST = "manifest.json"
_FORMAT, _VERSION = "fresnelfit-dataset-collection", 1
_SETTINGS = ".data_synth.settings.json"
_SETTINGS_FORMAT = "data_synth-make-settings"
_RECORD, _RECORD_FORMAT = "data_synth.json", "data_synth-sample"  # in each sample folder
_LOCK = ".data_synth.lock"
_TMP_PREFIX = ".data_synth.tmp."
_SAMPLE = re.compile(r"sample_(\d{5,})")
MAX_N, MAX_SEED = 100_000, 2**32 - 1
#: The largest noise (a multiple of the mean pixel): beyond it the noise alone is the image,
#: and float32 pixels overflow long before 1e38.
MAX_NOISE = 1e3
# (name, lowest, highest) of the size arguments; the bounds are the module docstring's.
_SIZES = (("resolution", 8, 4096), ("views", 1, 1000), ("cube", 1, 512))
# The settings a resume must repeat, in the order the manifest lists them.
_KEYS = ("seed", "renderer", "noise", "resolution", "views", "cube", "environments", "objects")
DISTRIBUTIONS = {
    "ior": "uniform(1.3, 2.5)",
    "exponent": "log-uniform(10, 300)",
    "kd": "uniform(0.1, 0.7)",
    "ks": 1.0,
    "fresnel": "exact dielectric (ior_outside 1)",
    "object": "uniform over the objects asked for (sphere: uv_sphere(32, 64); torus: torus(0.75, "
    "0.32, 64, 32))",
    "environment": "uniform over the environments asked for, as a 6 x cube^2 cube map",
    "camera": "look_at the origin, azimuth uniform(0, 2 pi), elevation uniform(0.1, 0.6) rad, "
    "distance 2.8 (sphere) or 3.2 (torus), 0.75 rad vertical field of view",
}
_OBJECTS = datasets.COLLECTION_OBJECTS


class ArgumentError(ValueError):
    """An argument of :func:`make` out of its range (module docstring): ``name`` is the argument
    (on the command line ``--name``), ``expected`` what it must be, ``got`` the value given."""

    def __init__(self, name: str, expected: str, got):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"{name} must be {expected}; got {got!r}")


class CollectionError(ValueError):
    """The folder holds a collection that this run may not write into: its settings differ, it
    has more samples than ``n``, a record of it is damaged, or another run is writing it."""


def make(
    out,
    n: int,
    seed: int = 0,
    *,
    renderer: str = "jax",
    noise: float = 0.0,
    resolution: int = 64,
    views: int = 1,
    cube: int = 16,
    environments_: tuple[str, ...] = environments.KINDS,
    objects: tuple[str, ...] = tuple(_OBJECTS),
    progress: bool = True,
) -> Path:
    """Write (or complete, or extend) the collection of ``n`` samples in folder ``out`` (module
    docstring: the arguments' ranges, what a resume may change); returns the manifest's path.

    Raises :class:`ArgumentError` for an argument out of range (before anything is written) and
    :class:`CollectionError` when ``out`` holds a collection this run may not continue."""
    n = _integer("n", n, 1, MAX_N)
    settings = _settings(seed, renderer, noise, resolution, views, cube, environments_, objects)
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise CollectionError(
            f"{out} is a symbolic link to {os.readlink(out)}, which does not exist: make that "
            "folder, or choose another output folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    with _interrupts(), _locked(out):
        draws, kept = _check_resume(out, n, settings)
        _remove_stale(out)
        staging = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=out))
        try:
            return _run(out, staging, n, settings, draws, kept, progress)
        finally:
            shutil.rmtree(staging, ignore_errors=True)


# --- arguments ------------------------------------------------------------------------------


def _integer(name, value, lo, hi) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= value <= hi:
        raise ArgumentError(name, f"an integer in [{lo}, {hi}]", value)
    return int(value)


def _settings(seed, renderer, noise, resolution, views, cube, envs, objects) -> dict:
    """The checked settings, as the manifest records them (keys :data:`_KEYS`)."""
    seed = _integer("seed", seed, 0, MAX_SEED)
    if renderer not in ("jax", "gl"):
        raise ArgumentError("renderer", "'jax' or 'gl'", renderer)
    if (
        isinstance(noise, bool)
        or not isinstance(noise, numbers.Real)
        or not (math.isfinite(noise) and 0 <= noise <= MAX_NOISE)
    ):
        raise ArgumentError("noise", f"a finite number from 0 to {MAX_NOISE:g}", noise)
    values = zip(_SIZES, (resolution, views, cube), strict=True)
    sizes = {name: _integer(name, v, lo, hi) for (name, lo, hi), v in values}
    names = {}
    for name, value, kinds in (
        ("environments", envs, environments.KINDS),
        ("objects", objects, tuple(_OBJECTS)),
    ):
        if isinstance(value, str) or not value or any(v not in kinds for v in value):
            raise ArgumentError(name, f"one or more of {', '.join(kinds)}", value)
        names[name] = [str(v) for v in value]
    return {"seed": seed, "renderer": renderer, "noise": float(noise), **sizes, **names}


# --- what is already in the folder ----------------------------------------------------------


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _is_names(v):
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


_CHECKS = {
    "seed": (_is_int, "an integer"),
    "renderer": (lambda v: isinstance(v, str), "a string"),
    "noise": (
        lambda v: isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v),
        "a finite number",
    ),
    "resolution": (_is_int, "an integer"),
    "views": (_is_int, "an integer"),
    "cube": (_is_int, "an integer"),
    "environments": (_is_names, "a list of names"),
    "objects": (_is_names, "a list of names"),
}


def _damaged(path: Path, problem: str) -> CollectionError:
    sample = path.parent.name if _SAMPLE.fullmatch(path.parent.name) else None
    fix = f"restore it, or remove {sample} (a run writes it again)" if sample else "restore it"
    return CollectionError(f"{path} is damaged: {problem}; {fix}, or choose another output folder")


def _wrong(field, expected, got) -> str:
    shown = repr(got)
    shown = shown if len(shown) <= 80 else shown[:77] + "..."
    return f"{field} must be {expected}; got {shown}"


def _load(path: Path) -> dict | None:
    """The JSON object in ``path`` (None when there is no file), or CollectionError."""
    if not os.path.lexists(path):
        return None
    if path.is_symlink() or not path.is_file():
        raise CollectionError(
            f"{path} is not a regular file (it is a link, a folder or a device); a collection's "
            "records must be regular files"
        )
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _damaged(path, f"it is not JSON ({err})") from None
    if not isinstance(record, dict):
        raise _damaged(path, _wrong("the file", "a JSON object", record))
    return record


def _recorded(path: Path, record: dict, fmt: str, *, legacy: bool) -> dict:
    """The settings ``record`` (read from ``path``) holds, each checked for its type.
    ``legacy``: a manifest written before the settings had environments and objects."""
    if (record.get("format"), record.get("version")) != (fmt, 1):
        got = (record.get("format"), record.get("version"))
        raise _damaged(path, _wrong("(format, version)", f"({fmt!r}, 1)", got))
    settings = {}
    for key in _KEYS:
        if key not in record and legacy and key in ("environments", "objects"):
            continue  # checked through the entries instead (_verify)
        check, expected = _CHECKS[key]
        if key not in record:
            raise _damaged(path, f"field {key!r} is missing")
        if not check(record[key]):
            raise _damaged(path, _wrong(f"field {key!r}", expected, record[key]))
        settings[key] = record[key]
    return settings


def _entries(path: Path, manifest: dict) -> list:
    n, samples = manifest.get("n"), manifest.get("samples")
    if not (_is_int(n) and n >= 1):
        raise _damaged(path, _wrong("field 'n'", "an integer >= 1", n))
    if not (isinstance(samples, list) and len(samples) == n):
        raise _damaged(path, _wrong("field 'samples'", f"a list of n = {n} entries", samples))
    for i, entry in enumerate(samples):
        if not isinstance(entry, dict):
            raise _damaged(path, _wrong(f"samples[{i}]", "a JSON object", entry))
    return samples


def _is_file(path: Path) -> bool:
    """Whether ``path`` is a regular file (not through a link)."""
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def _problem(entry: os.DirEntry) -> str | None:
    """What keeps the sample folder ``entry`` from being one this run may keep, or None."""
    if entry.is_symlink():
        return f"is a symbolic link (to {os.readlink(entry.path)}), not a sample folder"
    if not entry.is_dir(follow_symlinks=False):
        return "is not a folder"
    with os.scandir(entry.path) as it:
        links = sorted(e.name for e in it if e.is_symlink())
    if links:
        return f"holds symbolic links ({', '.join(links)}), not files of its own"
    if not _is_file(Path(entry.path) / dataset.SCENE):
        return f"is not a complete sample (it has no {dataset.SCENE})"
    return None


def _on_disk(out: Path) -> list[int]:
    """The indices of the sample folders in ``out``; CollectionError for one that is a link (to
    another collection's sample, say), holds a link, or is not complete."""
    found = []
    with os.scandir(out) as it:
        for entry in it:
            m = _SAMPLE.fullmatch(entry.name)
            if m and (problem := _problem(entry)):
                raise CollectionError(
                    f"{entry.path} {problem}: remove it (a run writes the sample again), or "
                    "choose another output folder"
                )
            if m:
                found.append(int(m[1]))
    return sorted(found)


def _differences(old: dict, settings: dict, where: str) -> list[str]:
    return [
        f"{k} {old[k]!r} ({where}) vs {settings[k]!r} (this run's)"
        for k in _KEYS
        if k in old and old[k] != settings[k]
    ]


def _check_resume(out: Path, n: int, settings: dict) -> tuple[dict, set]:
    """Refuse (CollectionError) a run that would not continue the collection in ``out``; returns
    the draws of the samples its manifest lists and of those on disk, each checked against its
    entry and its folder, and the indices of the sample folders there."""
    manifest, saved, kept = _load(out / MANIFEST), _load(out / _SETTINGS), _on_disk(out)
    if manifest is None and saved is not None and not kept:
        # A run recorded its settings but wrote no sample (it failed, or was killed, first):
        # there is nothing to continue, so this run's settings replace its record.
        (out / _SETTINGS).unlink()
        saved = None
    diffs = []
    if manifest is not None:
        old = _recorded(out / MANIFEST, manifest, _FORMAT, legacy=True)
        diffs += _differences(old, settings, f"the collection's, in {MANIFEST}")
    if saved is not None:
        old = _recorded(out / _SETTINGS, saved, _SETTINGS_FORMAT, legacy=False)
        diffs += _differences(old, settings, f"the collection's, in {_SETTINGS}")
    if diffs:
        raise CollectionError(
            f"cannot resume the collection in {out} with other settings: {'; '.join(diffs)}. "
            "Only n may change on a resume (and only grow); run again with the collection's "
            "settings, or choose another output folder"
        )
    entries = [] if manifest is None else _entries(out / MANIFEST, manifest)
    have = max([len(entries), *(i + 1 for i in kept)])
    if n < have:
        raise CollectionError(
            f"n is {n} but the collection in {out} already has {have} samples (up to "
            f"sample_{have - 1:05d}); n may only grow on a resume: ask for n >= {have}, or remove "
            "the sample folders beyond n first, or choose another output folder"
        )
    draws = _verify(out / MANIFEST, entries, settings)
    _check_samples(out, kept, settings, draws)
    return draws, set(kept)


def _entry(i: int, draw) -> dict:
    env_name, obj, material = draw[:3]
    entry = {
        "folder": f"sample_{i:05d}",
        "environment": env_name,
        "object": obj,
        "truth": dataset.material_to_json(material),
    }
    return json.loads(json.dumps(entry))  # as it reads back from the manifest


def _draw_sample(root, i: int, settings: dict):
    key = jax.random.fold_in(root, i)
    return datasets.collection_draw(
        key, settings["environments"], settings["objects"], settings["views"]
    )


def _verify(path: Path, entries: list, settings: dict) -> dict:
    """The draws of samples ``0 .. len(entries) - 1``; CollectionError unless each is the entry
    the manifest at ``path`` lists for it."""
    root = jax.random.PRNGKey(settings["seed"])
    draws = {}
    for i, old in enumerate(entries):
        draw = _draw_sample(root, i, settings)
        new = _entry(i, draw)
        if old != new:
            fields = sorted(k for k in new.keys() | old.keys() if old.get(k) != new.get(k))
            raise CollectionError(
                f"{path} does not describe its samples: samples[{i}] records other "
                f"{', '.join(fields)} than these settings draw ({_short(old)} vs {_short(new)}); "
                "it was edited, or written with other settings: restore it, or choose another "
                "output folder"
            )
        draws[i] = draw
    return draws


def _check_samples(out: Path, kept: list, settings: dict, draws: dict) -> None:
    """CollectionError unless each sample folder ``kept`` in ``out`` holds what this run draws
    for it (its scene.json, and its record of settings when it has one); adds their draws to
    ``draws``."""
    root = jax.random.PRNGKey(settings["seed"])
    for i in kept:
        if i not in draws:
            draws[i] = _draw_sample(root, i, settings)
        draw = draws[i]
        folder = out / f"sample_{i:05d}"
        diffs = _scene_differences(folder, draw, settings)
        record = _load(folder / _RECORD)  # None: by a data_synth older than the record
        if record is not None:
            old = _recorded(folder / _RECORD, record, _RECORD_FORMAT, legacy=False)
            diffs += _differences(old, settings, f"the sample's, in {folder.name}/{_RECORD}")
        if diffs:
            raise CollectionError(
                f"cannot resume the collection in {out}: {folder.name} is not the sample these "
                f"settings draw for it: {'; '.join(diffs)}. It was written with other settings "
                "or for another collection: run again with the collection's settings, or remove "
                f"{folder.name} (a run writes it again), or choose another output folder"
            )


def _scene_differences(folder: Path, draw, settings: dict) -> list[str]:
    """The fields of the scene.json in ``folder`` that differ from what ``draw`` writes."""
    scene, where = _load(folder / dataset.SCENE), f"{folder.name}/{dataset.SCENE}"
    mesh, n_views = _OBJECTS[draw[1]][0], len(draw[3])
    diffs = datasets.collection_differences(scene, mesh, draw[2], n_views, settings["renderer"])
    return [f"{k} {_short(a)} (in {where}) vs {_short(b)} (this run's draw)" for k, (a, b) in diffs]


def _short(x) -> str:
    s = json.dumps(x)
    return s if len(s) <= 120 else s[:117] + "..."


# --- the lock and the temporaries -----------------------------------------------------------


def _try_lock(fd: int) -> bool:
    """Take the exclusive lock on ``fd`` without waiting; False when another process has it."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextlib.contextmanager
def _locked(out: Path):
    """Hold the lock on the collection in ``out`` (module docstring) for the block.  The lock
    file stays: removing it would let a run that opened it lock a file no longer there."""
    path = out / _LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
    except OSError as err:
        raise OSError(f"cannot open the lock file {path}: {err.strerror}") from err
    try:
        if not _try_lock(fd):
            raise CollectionError(
                f"another `python -m data_synth make` is writing the collection in {out} (it "
                f"holds the lock {path}); wait until it ends, or choose another output folder"
            )
        yield
    finally:
        os.close(fd)  # releases the lock


_INTERRUPTED: list = []  # the SIGINTs that _interrupts has seen


@contextlib.contextmanager
def _interrupts():
    """Ctrl-C in the block raises KeyboardInterrupt as usual and is also noted, so that one that
    lands in a callback that cannot raise (JAX's gc callback, where Python ignores it and prints
    an unraisable exception) still stops the run before its next sample (:func:`_write_samples`)
    and prints nothing.  Only in the main thread, where no other handler is installed."""
    handling = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if not handling or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_interrupt(signum, frame):
        _INTERRUPTED.append(signum)
        raise KeyboardInterrupt

    def unraisable(info):
        if not (_INTERRUPTED and issubclass(info.exc_type, KeyboardInterrupt)):
            hook(info)

    hook = sys.unraisablehook
    signal.signal(signal.SIGINT, on_interrupt)
    sys.unraisablehook = unraisable
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.unraisablehook = hook
        _INTERRUPTED.clear()


def _stop_if_interrupted() -> None:
    if _INTERRUPTED:  # a Ctrl-C that could not raise where it landed (_interrupts)
        raise KeyboardInterrupt


def _remove_stale(out: Path) -> None:
    """Remove the temporary folders of runs that were killed (only called under the lock, so
    no run that made one is alive); only folders named as this module names them."""
    with os.scandir(out) as it:
        stale = [
            e.path for e in it if e.name.startswith(_TMP_PREFIX) and e.is_dir(follow_symlinks=False)
        ]
    for path in stale:
        shutil.rmtree(path)


def _replace_text(staging: Path, target: Path, text: str) -> Path:
    tmp = staging / target.name
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, target)
    return target


# --- writing --------------------------------------------------------------------------------


def _run(out: Path, staging: Path, n, settings: dict, draws: dict, kept: set, progress) -> Path:
    if not (out / MANIFEST).exists() and not (out / _SETTINGS).exists():
        record = {"format": _SETTINGS_FORMAT, "version": 1, **settings}
        _replace_text(staging, out / _SETTINGS, json.dumps(record, indent=1) + "\n")
    entries = _write_samples(out, staging, n, settings, draws, kept, progress)
    manifest = {
        "format": _FORMAT,
        "version": _VERSION,
        "seed": settings["seed"],
        "n": n,
        **{k: settings[k] for k in _KEYS[1:]},
        "distributions": DISTRIBUTIONS,
        "samples": entries,
    }
    path = _replace_text(staging, out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    (out / _SETTINGS).unlink(missing_ok=True)  # the manifest records the settings now
    return path


def _write_samples(out, staging, n, settings, draws, kept, progress) -> list:
    from tqdm import tqdm

    ctx = None
    if settings["renderer"] == "gl":
        from fresnelfit.gl import create_context

        ctx = create_context()
    root = jax.random.PRNGKey(settings["seed"])
    entries = []
    bar = tqdm(range(n), desc="data_synth make", unit="sample", disable=not progress)
    try:
        for i in bar:  # (closed on an interrupt too, so that a message starts on its own line)
            _stop_if_interrupted()
            draw = draws.pop(i) if i in draws else _draw_sample(root, i, settings)
            entries.append(_entry(i, draw))
            folder = out / f"sample_{i:05d}"
            if i in kept:  # written whole by an earlier run, checked by _check_samples
                continue
            if os.path.lexists(folder):
                raise CollectionError(
                    f"{folder} appeared while this run was writing (not made by a data_synth "
                    "run: this one holds the lock); remove it and run again"
                )
            _write_sample(staging / folder.name, draw, settings, ctx)
            os.replace(staging / folder.name, folder)
        _stop_if_interrupted()
    finally:
        bar.close()
        if ctx is not None:
            ctx.release()
    return entries


def _write_sample(folder: Path, draw, settings: dict, ctx) -> None:
    env_name, obj, material, cams, env_key = draw
    mesh, args = _OBJECTS[obj][0], {k: settings[k] for k in ("renderer", "resolution", "cube")}
    datasets.collection_sample(
        folder, env_name, env_key, mesh, material, cams, noise=settings["noise"], ctx=ctx, **args
    )
    record = {"format": _RECORD_FORMAT, "version": 1, **settings}
    (folder / _RECORD).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
