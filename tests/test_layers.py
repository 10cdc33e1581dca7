"""The dependency picture of docs/architecture.md, checked on every module's imports.

    cli ──► service ──► core ◄── adapters        (service reaches adapters only through the
     │         │                    │             registry, ``import adapters``)
     └────────►└──────► model ◄─────┘

``model`` and ``core`` import nothing of ours; nothing imports ``cli``, ``bench`` or ``tests``.
An import inside a function needs a reason in a comment on its line.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("core", "model", "service", "adapters", "cli", "migrations", "bench", "tests")
ALLOWED: dict[str, set[str]] = {
    "core": {"core"},
    "model": {"model"},
    "adapters": {"adapters", "core", "model"},
    "service": {"service", "core", "model", "migrations", "adapters"},
    "migrations": {"migrations", "service"},
    "cli": {"cli", "service", "core", "model", "adapters"},
}


def modules(package: str) -> Iterator[Path]:
    yield from sorted((ROOT / package).rglob("*.py"))


def imports(path: Path) -> Iterator[tuple[int, str, bool]]:
    """(line, imported module, inside a function) for every import of ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nested: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            nested |= {id(n) for n in ast.walk(node) if n is not node}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, id(node) in nested
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module, id(node) in nested


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_run_only_downward(package: str) -> None:
    wrong = [f"{path.relative_to(ROOT)}:{line} imports {module}"
             for path in modules(package) for line, module, _ in imports(path)
             if module.split(".")[0] in OURS and module.split(".")[0] not in ALLOWED[package]]
    assert not wrong, "\n".join(wrong)


def test_the_service_reaches_adapters_only_through_the_registry() -> None:
    wrong = [f"{path.relative_to(ROOT)}:{line} imports {module}"
             for path in modules("service") for line, module, _ in imports(path)
             if module.startswith("adapters.")]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_function_level_imports_say_why(package: str) -> None:
    silent = []
    for path in modules(package):
        lines = path.read_text(encoding="utf-8").splitlines()
        silent += [f"{path.relative_to(ROOT)}:{line} imports {module}"
                   for line, module, inside in imports(path)
                   if inside and "#" not in lines[line - 1]]
    assert not silent, "\n".join(silent)


def test_the_check_sees_a_violation(tmp_path: Path) -> None:
    """The parser finds a nested import and its module (so an empty result means something)."""
    sample = tmp_path / "sample.py"
    sample.write_text("import os\n\ndef f():\n    from service.db import make_engine\n")
    assert list(imports(sample)) == [(1, "os", False), (4, "service.db", True)]
