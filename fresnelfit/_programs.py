"""Compiled programs kept across processes: :func:`jit`, an ``equinox.filter_jit`` whose
executables a new process loads instead of tracing the function again.

JAX's persistent compilation cache (:mod:`fresnelfit._cache`) spares a new process the XLA
compilation, but not the tracing and lowering that compute its key: for a warm first 256^2
render those were 1.2 of its 1.5 s.  A function decorated with :func:`jit` keeps, in
``programs/`` of :func:`fresnelfit._cache.cache_dir`, the executable of each of its eager calls,
named by a hash of everything that determines the program:

* the function (module and name) and the source of the whole ``fresnelfit`` package;
* the versions of Python, JAX, jaxlib, equinox, optimistix, lineax and NumPy; the devices and
  the CPU's instruction set; ``XLA_FLAGS`` and the ``JAX_*`` and ``FRESNELFIT_*`` variables;
  JAX's tracing configuration (``jax_enable_x64``, matmul precision, ...);
* the arguments' structure, the shape, dtype and weak type of each array argument, and the
  value of every other argument (pickled; equinox's rule: non-arrays are static), provided
  the functions and classes those refer to come from this package, those libraries or Python
  itself (``__main__.shader`` names different code in different scripts).

A later process with the same hash loads the executable and runs it: no tracing, no lowering.
What the hash cannot vouch for goes through ``equinox.filter_jit`` as before: calls under a
transformation (``jit``, ``grad``, ``vmap``: the arguments are tracers) or ``disable_jit``,
arrays on another device or sharded over several, static arguments that cannot be pickled (a
lambda) or that refer to other modules' code, and programs JAX cannot serialize (closed-over
constants).  Within a process the executables are held like ``jax.jit``'s, so steady-state
calls cost what ``filter_jit``'s do.  A file that cannot be read is compiled again and
replaced; deleting the folder is always safe.

Only executables compiled in this process are saved: one that JAX's own cache loaded does not
serialize again whole on CPU (jaxlib 0.10.2: a later process running it fails with "Function
wrapped_slice not found"), so each program is lowered under a name of its own, which JAX's
cache holds only when an earlier process compiled it and its file was lost since; it is then
compiled under yet another name.  Executables are machine code for this machine: the folder is
per user, like JAX's own cache, and only this package's programs are loaded from it.
"""

from __future__ import annotations

import enum
import functools
import hashlib
import importlib.metadata
import io
import os
import pickle
import platform
import sys
import tempfile
import threading
import time
import types
import warnings
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from jax.sharding import SingleDeviceSharding

from . import _cache

try:  # JAX internals (as of jax 0.10): without them, every call is plain equinox.filter_jit
    from jax._src import config as _jax_config
    from jax._src import core as _jax_core
    from jax._src.lax import linalg as _jax_linalg
    from jax.experimental import serialize_executable

    _AVAILABLE = all(
        callable(f)
        for f in (
            _jax_config.trace_context,
            _jax_config.trace_context_names,
            _jax_core.trace_state_clean,
            _jax_linalg.initialize_lapack,
            serialize_executable.serialize,
            serialize_executable.deserialize_and_load,
        )
    )
except (ImportError, AttributeError):
    _AVAILABLE = False

__all__ = ["FORMAT", "jit"]

#: Bumped whenever what a program file holds changes (files of another version are not read).
FORMAT = 1
_SIMPLE = (type(None), bool, int, float, str, enum.Enum)
_ARRAYS = (jax.Array, np.ndarray, np.generic)  # equinox.is_array: the traced arguments


class _Slot:
    """Stands for the ``i``-th array of a program's output in its saved output template."""

    __slots__ = ("i",)

    def __init__(self, i: int):
        self.i = i

    def __getstate__(self):
        return self.i

    def __setstate__(self, i):
        self.i = i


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
_KNOWN = ("fresnelfit", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy")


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
            treedef, mask, avals, config, folder = shape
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
                entry = _JITTED
            else:
                entry = _load(folder, key) or self._compile(folder, key, leaves, treedef, mask)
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
        # Only a program compiled here is saved: one that JAX's own cache loaded cannot be
        # serialized again whole (on CPU, running it after a reload fails: "Function
        # wrapped_slice not found").  Named by its key, it is in JAX's cache only if an earlier
        # process compiled it and its file was lost since: then once more under a name of
        # its own, which JAX's cache cannot hold.
        for salt in ("", f"_{os.getpid()}_{time.monotonic_ns()}"):
            template.clear()
            flat.__name__ = flat.__qualname__ = key.replace("-", "_") + salt
            lowered = jax.jit(flat).lower(*arrays)
            _LOADED.hit = False
            compiled = lowered.compile()
            if not _LOADED.hit:
                _save(folder, key, compiled, template[0])
                break
        return _entry_of(compiled, template[0])


def _entry_of(compiled, template) -> tuple:
    """``(executable, output structure, output leaves)``, the arrays as :class:`_Slot`."""
    parts, out_tree = jax.tree.flatten(template)
    return compiled, out_tree, parts


def _same(a: tuple, b: tuple) -> bool:
    return len(a) == len(b) and all(x is y for x, y in zip(a, b, strict=True))


class _Loaded(threading.local):
    hit = False


_LOADED = _Loaded()


def _on_event(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _LOADED.hit = True


jax.monitoring.register_event_listener(_on_event)


def _save(folder: Path, key: str, compiled, template) -> None:
    """Write the program under a temporary name, then rename it (a reader sees all or none);
    silently nothing when it cannot be serialized or written (a later process compiles it)."""
    try:
        payload, in_tree, out_tree = serialize_executable.serialize(compiled)
        data = pickle.dumps(
            {
                "format": FORMAT,
                "executable": payload,
                "in": in_tree,
                "out": out_tree,
                "template": template,
            },
            protocol=5,
        )
    except Exception:  # constants JAX cannot serialize, an output that cannot be pickled
        return
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=key + ".", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, folder / f"{key}.jaxexe")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:  # a read-only or full disk: run on without saving
        return


def _load(folder: Path, key: str):
    """The program saved under ``key``, or ``None`` (none, another format, a damaged file)."""
    path = folder / f"{key}.jaxexe"
    try:
        data = path.read_bytes()
    except OSError:
        return None
    try:
        saved = pickle.loads(data)
        if not isinstance(saved, dict) or saved.get("format") != FORMAT:
            return None
        # The LAPACK kernels a CPU program calls are set up when JAX lowers one (which a loaded
        # program skipped): as JAX does for the programs jax.export loads.
        _jax_linalg.initialize_lapack()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            compiled = serialize_executable.deserialize_and_load(
                saved["executable"], saved["in"], saved["out"]
            )
        return _entry_of(compiled, saved["template"])
    except Exception:  # truncated, or written by an incompatible build: compile again
        return None


def jit(fn):
    """``equinox.filter_jit(fn)`` whose eager calls' executables are kept on disk for later
    processes (module docstring).  For module-level functions of the package."""
    return Program(fn)
