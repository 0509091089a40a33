"""Timings are quoted in one place: benchmarks/RESULTS.md (and the README, from the same run).

A docstring that says how long something takes goes stale with the next change, and four of
them once quoted four different first-call times for the same render.  Every docstring of the
package (modules, classes, functions) is read with ``ast``; none may quote a duration.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import fresnelfit

# A number followed by a unit of time: "0.3 s", "1.5 s", "410 ms", "12 seconds", "2 min".
DURATION = re.compile(r"\b\d+(?:\.\d+)?\s?(?:s|ms|µs|us|seconds?|minutes?|min)\b(?![-/^])")


def _durations(text: str) -> list[str]:
    # "2 s - 1" and "1 - 2 s" are texture coordinates, not durations.
    text = re.sub(r"\d\s?s\s?[-+]\s?\d|\d\s?[-+]\s?\d\s?s\b", "", text)
    return [m.group(0) for m in DURATION.finditer(text)]


def _docstrings(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "name", "<module>"), doc


def test_no_docstring_quotes_a_duration():
    root = Path(fresnelfit.__file__).parent
    found = []
    for path in sorted(root.rglob("*.py")):
        for name, doc in _docstrings(path):
            found += [f"{path.relative_to(root)}:{name}: {d!r}" for d in _durations(doc)]
    assert not found, "durations belong in benchmarks/RESULTS.md:\n" + "\n".join(found)


def test_the_check_finds_a_duration():
    assert _durations("a warm first 256^2 render 0.3 s instead of 1.5 s") == ["0.3 s", "1.5 s"]
    assert _durations("measured: 410 ms, 12 seconds") == ["410 ms", "12 seconds"]
    assert _durations("(X, Z) = (2 s - 1, 2 t - 1); x = 1 - 2 s") == []
