"""Compiled programs kept across processes: :func:`jit`, an ``equinox.filter_jit`` whose
programs a new process reads back instead of tracing the function again.

JAX's persistent compilation cache (:mod:`fresnelfit._cache`) spares a new process the XLA
compilation, but not the tracing and lowering that compute its key, which are most of a warm
first call.  A function decorated with :func:`jit` keeps, in ``programs/`` of the cache folder,
each of its eager calls as a ``jax.export`` program (StableHLO, JAX's public serialized form),
named by a hash of everything that determines it:

* the function (module and name) and the source of the whole ``fresnelfit`` package;
* the versions of Python, JAX, jaxlib, equinox, optimistix, lineax and NumPy; the devices and
  the CPU's instruction set; ``XLA_FLAGS`` and the ``JAX_*`` and ``FRESNELFIT_*`` variables;
  JAX's tracing configuration (``jax_enable_x64``, matmul precision, ...);
* the arguments' structure, the shape, dtype and weak type of each array argument, and the
  value of every other argument (equinox's rule: non-arrays are static; pickled into the
  hash, never read back), provided the functions and classes those refer to come from this
  package, those libraries or Python itself (``__main__.shader`` names different code in
  different scripts).

A later process with the same hash reads the program, lowers the small call to it and compiles
it, which JAX's persistent cache answers with the executable an earlier process compiled: no
tracing of fresnelfit's code.  What the hash cannot vouch for goes through
``equinox.filter_jit`` as before: calls under a transformation (``jit``, ``grad``, ``vmap``: the
arguments are tracers) or ``disable_jit``, arrays on another device or sharded over several,
static arguments that cannot be pickled (a lambda) or that refer to other modules' code, outputs
whose structure :mod:`fresnelfit._treecodec` cannot write, and programs ``jax.export`` refuses.
Within a process the executables are held like ``jax.jit``'s, so steady-state calls cost what
``filter_jit``'s do.

**Files.**  A program file holds a magic line, a JSON header (format, its own key, the output's
structure as :mod:`fresnelfit._treecodec` JSON), the serialized ``jax.export`` program and a
SHA-256 of both; it is read only through :func:`fresnelfit._cache.read_file` (a private folder,
a regular file of the user's, no link) and never unpickled.  A file whose checksum, key,
format or argument shapes do not match is treated as absent: compiled again and replaced.
Deleting the folder is always safe.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import importlib.metadata
import io
import json
import os
import pickle
import platform
import sys
import types
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from jax.sharding import SingleDeviceSharding

from . import _cache, _treecodec
from ._treecodec import Slot as _Slot

try:  # JAX internals (as of jax 0.10): without them, every call is plain equinox.filter_jit
    from jax._src import config as _jax_config
    from jax._src import core as _jax_core

    _AVAILABLE = all(
        callable(f)
        for f in (
            _jax_config.trace_context,
            _jax_config.trace_context_names,
            _jax_core.trace_state_clean,
        )
    )
except (ImportError, AttributeError):
    _AVAILABLE = False
try:  # jax.export's serialization needs flatbuffers (a dependency of fresnelfit)
    import flatbuffers  # noqa: F401
except ImportError:
    _AVAILABLE = False

__all__ = ["FORMAT", "jit"]

#: Bumped whenever what a program file holds changes (files of another version are not read).
FORMAT = 2
#: The first bytes of a program file.
MAGIC = b"fresnelfit program\n"
SUFFIX = ".jaxprog"
_SIMPLE = (type(None), bool, int, float, str, enum.Enum)
_ARRAYS = (jax.Array, np.ndarray, np.generic)  # equinox.is_array: the traced arguments


class _ArrayHere:
    """Marks an array argument's place in the pickled static arguments (pickled by name)."""

    def __reduce__(self):
        return "_ARRAY"


_ARRAY = _ArrayHere()


class _Unsupported(Exception):
    """This call goes through ``equinox.filter_jit`` (module docstring)."""


#: Where the functions and classes a static argument refers to may come from: this package
#: and the libraries whose versions are hashed (and Python's own).  Any other module's names
#: say nothing about their code (``__main__.shader`` in two scripts), so such a call is not kept.
_KNOWN = _treecodec.MODULES


@functools.cache
def _environment() -> bytes:
    """What every program's hash shares in a process: the package's source, the versions of
    it and its libraries, the devices."""
    h = hashlib.sha256()
    package = Path(__file__).parent
    for path in sorted(package.rglob("*.py")):
        h.update(str(path.relative_to(package)).encode())
        h.update(path.read_bytes())
    versions = [platform.python_version(), platform.machine()]
    for dist in _KNOWN[1:]:
        try:
            versions.append(f"{dist}=={importlib.metadata.version(dist)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{dist}==?")
    h.update(repr(versions).encode())
    devices = [(d.platform, d.device_kind, d.id, d.process_index) for d in jax.devices()]
    client = jax.devices()[0].client
    h.update(repr((jax.default_backend(), devices, jax.process_count())).encode())
    h.update(repr((client.platform_version, platform.processor(), _cpu_flags())).encode())
    return h.digest()


def _cpu_flags() -> str:
    """The CPU's instruction-set flags (a CPU program is machine code for them: a cache
    folder shared with another machine must not hand it over)."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.platform()


def _variables() -> bytes:
    """The environment variables that may change a program (read at each new key: a test or
    notebook may set ``FRESNELFIT_MEMORY_LIMIT`` after the first call)."""
    env = sorted(
        (k, v)
        for k, v in os.environ.items()
        if k == "XLA_FLAGS" or k.startswith(("JAX_", "FRESNELFIT_"))
    )
    return repr(env).encode()


def _tracing_config() -> tuple:
    """JAX's configuration that tracing reads (the key of its own in-process caches), as plain
    values; :class:`_Unsupported` if a context (a mesh, a named axis) holds anything else."""
    out = []
    names, values = _jax_config.trace_context_names(), _jax_config.trace_context()
    if len(names) != len(values):  # another JAX than the one this was written for
        raise _Unsupported("trace_context")
    for name, value in zip(names, values, strict=True):
        if isinstance(value, _SIMPLE):
            out.append((name, value))
        elif isinstance(value, tuple) and not value:
            out.append((name, ()))
        elif name != "axis_env_state":  # empty outside any trace, which a call here is
            raise _Unsupported(name)
    if jax.config.jax_disable_jit:
        raise _Unsupported("disable_jit")
    return tuple(out)


def tracing_context() -> tuple | None:
    """This thread's tracing configuration as :class:`Program` keys it (None where programs
    are not kept under it): what a caller compares before warming programs on another thread,
    whose configuration is its own."""
    try:
        return _tracing_config()
    except _Unsupported:
        return None


def _aval(leaf):
    """What the program depends on of an array argument: its abstract value (shape, dtype,
    weak type); :class:`_Unsupported` for one that is not on the default device alone."""
    if isinstance(leaf, jax.Array):
        if isinstance(leaf, _jax_core.Tracer):
            raise _Unsupported("tracer")
        sharding = leaf.sharding
        if (
            not isinstance(sharding, SingleDeviceSharding)
            or sharding.device_set != _default()
            or sharding.memory_kind != _default_memory()
        ):
            raise _Unsupported("device")  # sharded, elsewhere, or in host memory
        return leaf.aval
    return (leaf.shape, leaf.dtype)  # NumPy


@functools.cache
def _default() -> set:
    return {jax.devices()[0]}


@functools.cache
def _default_memory() -> str | None:
    try:
        return jax.devices()[0].default_memory().kind
    except Exception:  # a backend without memory kinds
        return None


def _aval_text(aval) -> str:
    if isinstance(aval, tuple):
        return f"numpy{tuple(aval[0])}{np.dtype(aval[1]).str}"
    return f"{tuple(aval.shape)}{np.dtype(aval.dtype).str}{'w' if aval.weak_type else ''}"


class _StaticPickler(pickle.Pickler):
    """Pickles a call's static arguments for its hash; refuses (:class:`_Unsupported`) a
    function or class from a module outside :data:`_KNOWN` and the standard library."""

    def reducer_override(self, obj):
        if isinstance(obj, type | types.FunctionType | types.BuiltinFunctionType):
            top = (getattr(obj, "__module__", None) or "").partition(".")[0]
            if top not in _KNOWN and top not in sys.stdlib_module_names:
                raise _Unsupported(f"{obj!r} from {top or 'an unnamed module'}")
        return NotImplemented


def _static_bytes(static) -> bytes:
    """The arguments (arrays replaced by :data:`_ARRAY`) as bytes that depend on their values
    alone (not on which of them are the same objects)."""
    buffer = io.BytesIO()
    pickler = _StaticPickler(buffer, protocol=5)
    # No memo: equal values pickle alike whether or not they are the same objects (a string
    # met twice is otherwise written once, then referred to).
    pickler.fast = True
    try:
        pickler.dump(static)
    except _Unsupported:
        raise
    except Exception as e:  # a lambda, a local class: nothing to name it by
        raise _Unsupported("static") from e
    return buffer.getvalue()


_JITTED = object()  # a call the hash cannot vouch for: equinox.filter_jit


class Program:
    """A function compiled like ``equinox.filter_jit``, whose executables outlive the process
    (module docstring).  Call it as the function; ``.jitted`` is the plain ``filter_jit``."""

    def __init__(self, fn):
        if not getattr(fn, "__module__", "").startswith("fresnelfit.") or "<locals>" in getattr(
            fn, "__qualname__", "<locals>"
        ):
            # Its code is in the hash only as part of the package's source.
            raise ValueError(
                f"fresnelfit._programs.jit takes module-level functions of fresnelfit; got {fn!r}"
            )
        functools.update_wrapper(self, fn)
        self.fn = fn
        self.jitted = eqx.filter_jit(fn)
        self._name = f"{fn.__module__}.{fn.__qualname__}"
        # ((structure, array positions, shapes, config, folder), static values) -> entry
        self._memory: dict[tuple, tuple] = {}
        self._last = None  # (shape, static values, entry) of the last call

    def __call__(self, *args, **kwargs):
        folder = _cache.program_dir() if _AVAILABLE else None
        if folder is None or not _jax_core.trace_state_clean():
            return self.jitted(*args, **kwargs)
        leaves, treedef = jax.tree.flatten((args, kwargs))
        mask = tuple(isinstance(x, _ARRAYS) for x in leaves)
        arrays = [x for x, m in zip(leaves, mask, strict=True) if m]
        values = tuple(x for x, m in zip(leaves, mask, strict=True) if not m)
        try:
            avals = tuple(_aval(x) for x in arrays)
            config = _tracing_config()
        except _Unsupported:
            return self.jitted(*args, **kwargs)
        shape = (treedef, mask, avals, config, folder)
        last = self._last
        if last is not None and last[0] == shape and _same(last[1], values):
            entry = last[2]  # a loop's next call: the same static objects (no hashing)
        else:
            entry = self._entry(shape, values, leaves)
            if entry is None:
                return self.jitted(*args, **kwargs)
            self._last = (shape, values, entry)
        if entry is _JITTED:
            return self.jitted(*args, **kwargs)
        compiled, out_tree, out_parts = entry
        out = compiled(*arrays)
        return out_tree.unflatten([out[x.i] if type(x) is _Slot else x for x in out_parts])

    def warm(self, *args, **kwargs) -> None:
        """Have the program for these arguments ready (from this process's memory, the disk,
        or compiled now) without running it: a caller can compile on another thread what it
        will call later.  Does nothing where a call would take the plain ``filter_jit``."""
        folder = _cache.program_dir() if _AVAILABLE else None
        if folder is None or not _jax_core.trace_state_clean():
            return
        leaves, treedef = jax.tree.flatten((args, kwargs))
        mask = tuple(isinstance(x, _ARRAYS) for x in leaves)
        arrays = [x for x, m in zip(leaves, mask, strict=True) if m]
        values = tuple(x for x, m in zip(leaves, mask, strict=True) if not m)
        try:
            shape = (treedef, mask, tuple(_aval(x) for x in arrays), _tracing_config(), folder)
        except _Unsupported:
            return
        self._entry(shape, values, leaves)

    def _entry(self, shape, values, leaves):
        """The program for these arguments: from this process's memory, the disk, or compiled
        now; :data:`_JITTED` when the hash cannot vouch for them, ``None`` for static values
        that cannot be hashed at all (``filter_jit`` then says what is wrong)."""
        try:
            # As JAX's own cache, by equality of the static values, and their types (1 == 1.0).
            fast = (shape, tuple((type(v), v) for v in values))
            entry = self._memory.get(fast)
        except TypeError:
            return None
        if entry is None:
            treedef, mask, avals, config, _ = shape
            # The arguments with a marker for each array, rebuilt by JAX so that dicts come in
            # its order (sorted keys), not in their order of insertion: pickled, they are the
            # structure and the static values (the treedef's text is not stable: it shows the
            # addresses of functions in its nodes, such as a bound method's).
            static = treedef.unflatten(
                [_ARRAY if m else x for x, m in zip(leaves, mask, strict=True)]
            )
            try:
                key = self._key(avals, config, static)
            except _Unsupported:
                key = None
            arrays = [x for x, m in zip(leaves, mask, strict=True) if m]
            # The folder is checked (private, the user's: fresnelfit._cache) before anything
            # is read from or written to it; an unsafe one keeps nothing (a warning said why).
            safe = None if key is None else _cache.folder("programs")
            if safe is None:
                entry = _JITTED
            else:
                entry = _load(safe, key, arrays) or self._compile(safe, key, leaves, treedef, mask)
            self._memory[fast] = entry
        return entry

    def _cache_size(self) -> int:
        """How many compiled programs this process holds (as ``jax.jit``'s ``_cache_size``):
        those run here, loaded or compiled, and those of the plain ``filter_jit``."""
        held = sum(1 for entry in self._memory.values() if entry is not _JITTED)
        return held + self.jitted._cached._cache_size()

    def _key(self, avals, config, static) -> str:
        h = hashlib.sha256(_environment())
        h.update(_variables())
        h.update(self._name.encode())
        h.update(repr(config).encode())
        h.update(repr([_aval_text(a) for a in avals]).encode())
        h.update(_static_bytes(static))
        name = self.fn.__qualname__.replace("<", "").replace(">", "").replace(".", "_")
        return f"{name}-{h.hexdigest()[:32]}"

    def _compile(self, folder: Path, key: str, leaves, treedef, mask):
        """Trace and export the program, save it, and compile the call to it that a later
        process will compile too (so that JAX's cache then answers that process); or
        :data:`_JITTED` when ``jax.export`` or :mod:`fresnelfit._treecodec` refuses it."""
        template = []

        def flat(*arrays):
            it = iter(arrays)
            args, kwargs = treedef.unflatten(
                [next(it) if m else x for x, m in zip(leaves, mask, strict=True)]
            )
            out = self.fn(*args, **kwargs)
            out_leaves, out_tree = jax.tree.flatten(out)
            parts, dynamic = [], []
            for x in out_leaves:
                if isinstance(x, _ARRAYS):
                    parts.append(_Slot(len(dynamic)))
                    dynamic.append(x)
                else:
                    parts.append(x)
            template.append(out_tree.unflatten(parts))
            return dynamic

        arrays = [x for x, m in zip(leaves, mask, strict=True) if m]
        flat.__name__ = flat.__qualname__ = key.replace("-", "_")
        try:
            exporter = jax.export.export(jax.jit(flat), disabled_checks=_lapack_targets())
            blob = bytes(exporter(*arrays).serialize())
            meta = json.dumps(
                {"format": FORMAT, "key": key, "output": _treecodec.encode(template[0])},
                separators=(",", ":"),
            ).encode()
        except Exception:  # a custom call export refuses, an effect, an output it cannot write
            return _JITTED
        _cache.write_file(folder, key + SUFFIX, _pack(meta, blob))
        # Run what a later process reads back: the program as deserialized from the file.
        entry = _entry_of(blob, template[0], arrays)
        return _JITTED if entry is None else entry


@functools.cache
def _lapack_targets() -> tuple:
    """``jax.export`` refuses custom calls whose targets it does not promise to keep across
    jaxlib versions, among them LAPACK kernels a fit's solver calls (``lapack_sormqr_ffi``).
    A kept program is read back only by the jaxlib that wrote it (its version is in the key),
    so jaxlib's own CPU LAPACK targets are allowed; any other custom call keeps its program
    out of the folder (plain ``filter_jit``)."""
    try:
        from jaxlib import lapack

        names = [entry[0] for entry in lapack.registrations()["cpu"]]
    except Exception:  # another jaxlib: nothing allowed beyond jax.export's own list
        return ()
    return tuple(jax.export.DisabledSafetyCheck.custom_call(n) for n in names)


def _entry_of(blob: bytes, template, arrays):
    """``(executable, output structure, output leaves)`` of the serialized program ``blob``,
    compiled for ``arrays``; ``None`` when it does not take them or gives another number of
    outputs than ``template`` has slots."""
    exported = jax.export.deserialize(bytearray(blob))
    parts, out_tree = jax.tree.flatten(template)
    slots = sum(1 for x in parts if type(x) is _Slot)
    avals = [(tuple(a.shape), np.dtype(a.dtype)) for a in exported.in_avals]
    if avals != [(tuple(np.shape(x)), np.dtype(x.dtype)) for x in arrays]:
        return None
    if len(exported.out_avals) != slots or exported.in_tree.num_leaves != len(arrays):
        return None
    compiled = jax.jit(exported.call).lower(*arrays).compile()
    return compiled, out_tree, parts


def _same(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))


def _pack(meta: bytes, blob: bytes) -> bytes:
    """A program file: :data:`MAGIC`, the lengths, the JSON header, the program and the
    SHA-256 of header and program (``fresnelfit._cache.checksum``)."""
    sizes = len(meta).to_bytes(8, "little") + len(blob).to_bytes(8, "little")
    return MAGIC + sizes + meta + blob + _cache.checksum(meta, blob).encode()


def _unpack(data: bytes, key: str):
    """``(output structure, program)`` of a program file, or ``None`` unless it is whole (its
    checksum), of this :data:`FORMAT` and saved under ``key`` (a renamed or swapped file is
    another program's)."""
    n = len(MAGIC)
    if len(data) < n + 16 + 64 or not data.startswith(MAGIC):
        return None
    meta_len = int.from_bytes(data[n : n + 8], "little")
    blob_len = int.from_bytes(data[n + 8 : n + 16], "little")
    start = n + 16
    if start + meta_len + blob_len + 64 != len(data):
        return None
    meta = data[start : start + meta_len]
    blob = data[start + meta_len : start + meta_len + blob_len]
    if data[-64:] != _cache.checksum(meta, blob).encode():
        return None
    try:
        header = json.loads(meta.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(header, dict) or header.get("format") != FORMAT or header.get("key") != key:
        return None
    try:
        template = _treecodec.decode(header.get("output"))
    except _treecodec.Unsupported:
        return None
    return template, blob


def _load(folder: Path, key: str, arrays):
    """The program saved under ``key``, compiled for ``arrays``, or ``None`` (none, another
    format, key or shape, a damaged or untrusted file: :func:`_unpack`,
    :func:`fresnelfit._cache.read_file`)."""
    data = _cache.read_file(folder, key + SUFFIX)
    if data is None:
        return None
    unpacked = _unpack(data, key)
    if unpacked is None:
        return None
    try:
        return _entry_of(unpacked[1], unpacked[0], arrays)
    except Exception:  # a program this JAX cannot read or compile: compile it again
        return None


def jit(fn):
    """``equinox.filter_jit(fn)`` whose eager calls' programs are kept on disk for later
    processes (module docstring).  For module-level functions of the package."""
    return Program(fn)
