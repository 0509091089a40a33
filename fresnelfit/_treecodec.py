"""Pytrees of plain values as JSON, read back without pickle.

:mod:`fresnelfit._programs` keeps, beside each serialized program, the structure of its output:
the containers, dataclasses and equinox Modules around the arrays (each array a numbered slot)
and the plain values among them.  A file read back must not run code, so this is not pickle:
:func:`encode` writes what it knows as tagged JSON and refuses anything else
(:class:`Unsupported`), and :func:`decode` rebuilds only

* ``None``, booleans, integers, floats (``inf``/``nan`` too) and strings;
* tuples, lists, dicts and named tuples of these;
* ``jax.ShapeDtypeStruct`` (shape, dtype, weak type; no sharding);
* classes, enum members and dtypes, named by module and qualified name and looked up with
  ``getattr`` in modules of :data:`MODULES` or Python's standard library (importing one runs
  only that package's own code, never code from the file);
* instances of dataclasses (equinox Modules are dataclasses) of such modules, made with
  ``object.__new__`` and their fields set one by one, as pickle would, but no ``__reduce__``,
  ``__setstate__`` or other method is called;
* :class:`Slot` ``i``: the ``i``-th array.

Anything :func:`decode` does not recognise raises :class:`Unsupported`.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import sys
from typing import Any

import jax
import numpy as np

__all__ = ["MODULES", "Slot", "Unsupported", "decode", "encode"]

#: The packages whose classes a decoded tree may hold (with Python's standard library).
MODULES = ("fresnelfit", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy")


class Unsupported(ValueError):
    """A value :func:`encode` cannot write, or a document :func:`decode` cannot read."""


class Slot:
    """Stands for the ``i``-th array of a tree."""

    __slots__ = ("i",)

    def __init__(self, i: int):
        self.i = i

    def __eq__(self, other):
        return type(other) is Slot and other.i == self.i

    def __hash__(self):
        return hash(("Slot", self.i))

    def __repr__(self):
        return f"Slot({self.i})"


def _name(cls: type) -> str:
    module = getattr(cls, "__module__", None) or ""
    qualname = getattr(cls, "__qualname__", "")
    if "<" in qualname or not _allowed(module):
        raise Unsupported(f"{cls!r} is not a class of {', '.join(MODULES)} or the standard library")
    return f"{module}:{qualname}"


def _allowed(module: str) -> bool:
    top = module.partition(".")[0]
    return top in MODULES or top in sys.stdlib_module_names or module == "builtins"


def encode(x: Any) -> Any:
    """``x`` as a JSON-able document (module docstring); :class:`Unsupported` otherwise."""
    if x is None or isinstance(x, bool | str):
        return x
    if type(x) is int:
        return x
    if type(x) is float:
        return x
    if type(x) is Slot:
        return {"slot": x.i}
    if isinstance(x, type):
        return {"class": _name(x)}
    if isinstance(x, enum.Enum):
        return {"enum": _name(type(x)), "name": x.name}
    if isinstance(x, np.dtype):
        return {"dtype": x.str}
    if type(x) is jax.ShapeDtypeStruct:
        if x.sharding is not None:
            raise Unsupported("a ShapeDtypeStruct with a sharding")
        return {"shape": list(x.shape), "dtype": np.dtype(x.dtype).str, "weak": bool(x.weak_type)}
    if type(x) is tuple:
        return {"tuple": [encode(v) for v in x]}
    if type(x) is list:
        return {"list": [encode(v) for v in x]}
    if type(x) is dict:
        return {"dict": [[encode(k), encode(v)] for k, v in x.items()]}
    if isinstance(x, tuple) and hasattr(type(x), "_fields"):
        return {"namedtuple": _name(type(x)), "items": [encode(v) for v in x]}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {}
        for f in dataclasses.fields(x):
            try:
                fields[f.name] = encode(object.__getattribute__(x, f.name))
            except AttributeError:
                raise Unsupported(f"{type(x).__name__}.{f.name} is not set") from None
        return {"object": _name(type(x)), "fields": fields}
    raise Unsupported(f"cannot encode a {type(x).__name__}")


def _lookup(name: Any) -> type:
    if not isinstance(name, str) or name.count(":") != 1:
        raise Unsupported(f"not a class name: {name!r}")
    module, qualname = name.split(":")
    if not _allowed(module):
        raise Unsupported(f"{module} is not among the allowed modules")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as err:
        raise Unsupported(f"no class {name}") from err
    if not isinstance(obj, type):
        raise Unsupported(f"{name} is not a class")
    return obj


def _tagged(doc: dict, tag: str, *, keys: tuple[str, ...] = ()) -> Any:
    if set(doc) != {tag, *keys}:
        raise Unsupported(f"malformed {tag!r} entry")
    return doc[tag]


_TAGS = ("slot", "class", "enum", "shape", "dtype", "tuple", "list", "dict", "namedtuple", "object")


def decode(doc: Any) -> Any:
    """The tree :func:`encode` wrote (module docstring); :class:`Unsupported` for anything
    else."""
    if doc is None or isinstance(doc, bool | int | float | str):
        return doc
    if not isinstance(doc, dict) or not doc:
        raise Unsupported(f"malformed entry {doc!r:.80}")
    tag = next((t for t in _TAGS if t in doc), None)
    if tag == "slot":
        i = _tagged(doc, "slot")
        if type(i) is not int or i < 0:
            raise Unsupported(f"malformed slot {i!r}")
        return Slot(i)
    if tag == "class":
        return _lookup(_tagged(doc, "class"))
    if tag == "enum":
        cls = _lookup(_tagged(doc, "enum", keys=("name",)))
        if not issubclass(cls, enum.Enum) or doc["name"] not in cls.__members__:
            raise Unsupported(f"no member {doc['name']!r} of {cls!r}")
        return cls[doc["name"]]
    if tag == "shape":
        shape = _tagged(doc, "shape", keys=("dtype", "weak"))
        if not isinstance(shape, list) or not all(type(n) is int and n >= 0 for n in shape):
            raise Unsupported(f"malformed shape {shape!r}")
        try:
            dtype = np.dtype(str(doc["dtype"]))
        except TypeError as err:
            raise Unsupported(str(err)) from None
        return jax.ShapeDtypeStruct(tuple(shape), dtype, weak_type=bool(doc["weak"]))
    if tag == "dtype":
        try:
            return np.dtype(str(_tagged(doc, "dtype")))
        except TypeError as err:
            raise Unsupported(str(err)) from None
    if tag in ("tuple", "list"):
        items = _tagged(doc, tag)
        if not isinstance(items, list):
            raise Unsupported(f"malformed {tag}")
        out = [decode(v) for v in items]
        return tuple(out) if tag == "tuple" else out
    if tag == "dict":
        items = _tagged(doc, "dict")
        if not isinstance(items, list) or not all(
            isinstance(kv, list) and len(kv) == 2 for kv in items
        ):
            raise Unsupported("malformed dict")
        try:
            return {decode(k): decode(v) for k, v in items}
        except TypeError as err:  # an unhashable key
            raise Unsupported(str(err)) from None
    if tag == "namedtuple":
        cls = _lookup(_tagged(doc, "namedtuple", keys=("items",)))
        items = doc["items"]
        if not (issubclass(cls, tuple) and hasattr(cls, "_fields")) or not isinstance(items, list):
            raise Unsupported("malformed named tuple")
        if len(items) != len(cls._fields):
            raise Unsupported(f"{cls.__name__} has {len(cls._fields)} fields")
        return cls._make(decode(v) for v in items)
    if tag == "object":
        cls = _lookup(_tagged(doc, "object", keys=("fields",)))
        fields = doc["fields"]
        if not dataclasses.is_dataclass(cls) or not isinstance(fields, dict):
            raise Unsupported(f"{cls!r} is not a dataclass")
        names = [f.name for f in dataclasses.fields(cls)]
        if sorted(names) != sorted(fields):
            raise Unsupported(f"{cls.__name__} has the fields {names}, not {sorted(fields)}")
        obj = object.__new__(cls)
        for name in names:
            object.__setattr__(obj, name, decode(fields[name]))
        return obj
    raise Unsupported(f"unknown entry {sorted(doc)}")
