"""The import graph: commands are thin, and what they share lives in library modules."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def command_modules() -> dict[str, Path]:
    """``"experiments.train" -> its file`` for every module that runs as ``python -m``."""
    found = {}
    for package in ("experiments", "envs"):
        for path in sorted((ROOT / package).glob("*.py")):
            if 'if __name__ == "__main__":' in path.read_text():
                found[f"{package}.{path.stem}"] = path
    return found


def imported(path: Path) -> set[str]:
    """The modules a file imports anywhere (lazy imports in functions included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_command_imports_another_command():
    commands = command_modules()
    assert {"experiments.train", "experiments.evaluate", "envs.collect"} <= set(commands)
    crossed = {
        name: sorted(imported(path) & (set(commands) - {name})) for name, path in commands.items()
    }
    assert {name: found for name, found in crossed.items() if found} == {}


def test_the_import_check_sees_lazy_imports(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from experiments.evaluate import main\n")
    assert "experiments.evaluate" in imported(module)


def test_the_libraries_under_experiments_import_no_command():
    commands = set(command_modules())
    libraries = [p for p in (ROOT / "experiments").glob("*/*.py") if p.parent.name != "zoo"]
    assert {p.parent.name for p in libraries} >= {"runs", "study", "reporting", "analysis", "cli"}
    crossed = {p.relative_to(ROOT).as_posix(): sorted(imported(p) & commands) for p in libraries}
    assert {path: found for path, found in crossed.items() if found} == {}
