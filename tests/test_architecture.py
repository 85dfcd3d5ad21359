"""The house as docs/architecture.md draws it: every module in its table, the shape the code
keeps (no function over 50 lines, no class over 250, no module over 400), the CLI on top, and
the docs whole inside the repository."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("can_dbc", "firmware", "plant", "hil")
ARCHITECTURE = ROOT / "docs" / "architecture.md"
LIMITS = {"function": 50, "class": 250, "module": 400}


def modules() -> list[Path]:
    """Every module, and the packages' __init__.py that define a class or function."""
    return sorted(p.relative_to(ROOT) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                  if p.name != "__init__.py" or re.search(r"^(class|def) ", p.read_text(), re.M))


def test_every_module_of_the_package_is_in_the_architectures_table():
    text = ARCHITECTURE.read_text()
    table = text.split("<!-- modules -->")[1].split("<!-- /modules -->")[0]
    listed = set(re.findall(r"^\| `([^`]+\.py)` \|", table, re.M))
    present = {str(p) for p in modules()}
    assert sorted(present - listed) == [], "modules missing from docs/architecture.md's table"
    assert sorted(listed - present) == [], "modules in docs/architecture.md's table that are gone"


def shapes():
    for path in modules():
        source = (ROOT / path).read_text()
        yield "module", str(path), len(source.splitlines())
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield "function", f"{path}:{node.name}", node.end_lineno - node.lineno + 1
            elif isinstance(node, ast.ClassDef):
                yield "class", f"{path}:{node.name}", node.end_lineno - node.lineno + 1


@pytest.mark.parametrize("kind", list(LIMITS))
def test_no_function_class_or_module_outgrows_its_limit(kind):
    over = [f"{where} ({n} lines)" for k, where, n in shapes() if k == kind and n > LIMITS[kind]]
    assert over == [], f"{kind}s over {LIMITS[kind]} lines: split them along what they do"


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    out |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    return out


def test_the_command_line_sits_on_top_nothing_of_the_library_imports_it():
    below = [p for p in modules() if p.parts[:2] != ("hil", "cli")]
    reaching_up = {str(p): sorted(m for m in imports_of(ROOT / p) if m.startswith("hil.cli"))
                   for p in below}
    assert {p: m for p, m in reaching_up.items() if m} == {}


def test_hils_root_holds_a_handful_of_modules_beside_its_packages():
    loose = sorted(p.name for p in (ROOT / "hil").glob("*.py"))
    assert loose == ["__init__.py", "api.py", "errors.py", "extras.py", "pytest_plugin.py", "signals.py"]


def test_the_docs_are_whole_inside_the_repository():
    # A clone has nothing beside it: no doc points outside the repository.
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        outside = re.findall(r"\.\./shared/[\w./-]+", doc.read_text())
        assert outside == [], f"{doc.name} points outside the repository: {outside}"
        for target in re.findall(r"\]\(([\w./-]+\.md)", doc.read_text()):
            assert (doc.parent / target).exists(), f"{doc.name} links to {target}, which is not there"
