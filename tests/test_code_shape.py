"""The code's shape: no function or method in the packages is longer than a screen."""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("experiments", "agents", "torch_sfa", "envs")
MAX_LINES = 80

#: functions not yet split, as "path:qualified name" -> their length when listed. The list may
#: only shrink: split one and remove it here; never add one or raise a length.
LONG_FUNCTIONS: dict[str, int] = {}


def function_lengths() -> Iterator[tuple[str, int]]:
    """``("path:qualified name", lines)`` of every function and method in the packages, nested
    ones included, counted from the ``def`` line to the last line (docstring included)."""

    def walk(node: ast.AST, path: str, prefix: str) -> Iterator[tuple[str, int]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                yield f"{path}:{prefix}{child.name}", child.end_lineno - child.lineno + 1
                yield from walk(child, path, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, path, f"{prefix}{child.name}.")
            else:
                yield from walk(child, path, prefix)

    for package in PACKAGES:
        for file in sorted((ROOT / package).rglob("*.py")):
            path = file.relative_to(ROOT).as_posix()
            yield from walk(ast.parse(file.read_text(), filename=path), path, "")


def test_no_function_is_longer_than_a_screen():
    long = {
        name: n for name, n in function_lengths() if n > MAX_LINES and name not in LONG_FUNCTIONS
    }
    assert not long, (
        f"functions over {MAX_LINES} lines: {long}; split them into helpers with names that say "
        "what they do (LONG_FUNCTIONS may only shrink)"
    )


def test_the_long_functions_listed_still_exist_and_have_not_grown():
    lengths = dict(function_lengths())
    problems = []
    for name, listed in LONG_FUNCTIONS.items():
        n = lengths.get(name)
        if n is None:
            problems.append(f"{name} no longer exists: remove it from LONG_FUNCTIONS")
        elif n <= MAX_LINES:
            problems.append(f"{name} is {n} lines now, short enough: remove it from LONG_FUNCTIONS")
        elif n > listed:
            problems.append(f"{name} grew from {listed} to {n} lines: split it instead")
    assert not problems, "\n".join(problems)
