"""fresnelfit's import graph, read statically from its source (nothing is imported): no module
imports another that (directly or through others) imports it back, and nothing in the product
imports the project's test-data generator, its tests or its benchmarks.

Every ``import`` and ``from ... import`` counts, at module level or inside a function (a lazy
import does not break a cycle, it only hides it), and so does ``importlib.import_module`` or
``__import__`` with a literal name.  A package's ``__init__`` is a module like the others, but
a module's import of its own package (or of a name from it) is no edge: Python imports the
package first in any case.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "fresnelfit"
FORBIDDEN = ("data_synth", "tests", "benchmarks")


def modules(package: Path) -> dict[str, Path]:
    """Every module of ``package`` by dotted name (``pkg.sub`` for ``pkg/sub/__init__.py``)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _literal_import(node: ast.Call) -> str | None:
    """The module named by ``importlib.import_module("x")`` or ``__import__("x")``, if literal."""
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
    if name not in ("import_module", "__import__") or not node.args:
        return None
    first = node.args[0]
    return first.value if isinstance(first, ast.Constant) and isinstance(first.value, str) else None


def imported_names(name: str, path: Path) -> list[tuple[str, int]]:
    """What module ``name`` (the file ``path``) imports, as absolute dotted names with the line:
    for ``from X import a`` both ``X.a`` and ``X`` (``a`` may be a submodule or a name)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                if node.level - 1 >= len(up):  # above the top package: not fresnelfit's
                    found.append(("<beyond the package>." + base, node.lineno))
                    continue
                base = ".".join(up[: len(up) - (node.level - 1)] + ([base] if base else []))
            found.append((base, node.lineno))
            found += [(f"{base}.{alias.name}", node.lineno) for alias in node.names]
        elif isinstance(node, ast.Call) and (literal := _literal_import(node)):
            found.append((literal, node.lineno))
    return found


def _module_of(target: str, known: dict[str, Path]) -> str | None:
    """The innermost known module ``target`` is or lies in (None: not one of ours)."""
    while target and target not in known:
        target = target.rpartition(".")[0]
    return target or None


def graph(known: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the modules it imports, less itself and its own packages."""
    edges = {}
    for name, path in known.items():
        targets = {_module_of(t, known) for t, _ in imported_names(name, path)}
        edges[name] = {
            t for t in targets if t is not None and t != name and not name.startswith(t + ".")
        }
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def _path_through(component: list[str], edges: dict[str, set[str]]) -> str:
    """One cycle inside ``component``, as ``a -> b -> ... -> a`` (for the failure message)."""
    members = set(component)
    path, node = [component[0]], component[0]
    while True:
        node = min(t for t in edges[node] if t in members)
        if node in path:
            return " -> ".join([*path[path.index(node) :], node])
        path.append(node)


def test_fresnelfit_has_no_import_cycle():
    edges = graph(modules(PACKAGE))
    assert sum(len(targets) for targets in edges.values()) > len(edges)  # the reader reads
    found = cycles(edges)
    assert not found, "import cycles in fresnelfit:\n" + "\n".join(
        _path_through(component, edges) for component in found
    )


def test_fresnelfit_imports_no_data_synth_tests_or_benchmarks():
    upward = [
        f"{path.relative_to(PACKAGE.parent)}:{line} imports {target}"
        for name, path in modules(PACKAGE).items()
        for target, line in imported_names(name, path)
        if target.partition(".")[0] in FORBIDDEN or target.startswith("<beyond")
    ]
    assert not upward, "fresnelfit must not depend on these:\n" + "\n".join(sorted(set(upward)))


# --------------------------------------------------------------------------------------------
# The reader itself, on a package written for the purpose


def _package(root: Path, files: dict[str, str]) -> dict[str, Path]:
    for rel, text in files.items():
        path = root / "pkg" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return modules(root / "pkg")


def test_the_reader_finds_cycles_hidden_in_functions_and_relative_imports(tmp_path):
    known = _package(
        tmp_path,
        {
            "__init__.py": "from . import a\n",
            "a.py": "from .sub import b\n",
            "sub/__init__.py": "from .. import a as _a  # through a package face\n",
            "sub/b.py": "def f():\n    from ..c import g\n",
            "c.py": "import importlib\nimportlib.import_module('pkg.a')\ng = 1\n",
            "d.py": "from . import c\nfrom .sub import b\n",
        },
    )
    edges = graph(known)
    assert edges["pkg.sub.b"] == {"pkg.c"}
    assert edges["pkg.sub"] == {"pkg.a"}  # not pkg (its own package)
    assert cycles(edges) == [["pkg.a", "pkg.c", "pkg.sub", "pkg.sub.b"]]
    assert _path_through(cycles(edges)[0], edges) == "pkg.a -> pkg.sub -> pkg.a"


def test_the_reader_finds_upward_imports(tmp_path):
    known = _package(tmp_path, {"__init__.py": "", "a.py": "def f():\n    import data_synth\n"})
    assert ("data_synth", 2) in imported_names("pkg.a", known["pkg.a"])
    assert not cycles(graph(known))
