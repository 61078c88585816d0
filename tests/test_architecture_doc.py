"""docs/architecture.md names every module of fluid/, fmb_tasks/ and policies/, and the
liquid library keeps its functions small enough to read."""

from __future__ import annotations

import ast
import fnmatch
import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("fluid", "fmb_tasks", "policies")


def _named(doc: str) -> tuple[set[str], list[str]]:
    """File names the doc mentions, and the glob patterns it uses (``layout_*.py``)."""
    tokens = set(re.findall(r"[\w*{},./-]+\.py", doc))
    names = {Path(t).name for t in tokens if "*" not in t}
    patterns = [Path(t).name for t in tokens if "*" in t]
    return names, patterns


def test_architecture_doc_names_every_module() -> None:
    doc = (REPO / "docs" / "architecture.md").read_text()
    names, patterns = _named(doc)
    missing = []
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            if path.name == "__init__.py":
                continue
            if path.name in names or any(fnmatch.fnmatch(path.name, p) for p in patterns):
                continue
            missing.append(str(path.relative_to(REPO)))
    assert not missing, f"docs/architecture.md does not name: {', '.join(missing)}"


MAX_FUNCTION_LINES = 80  # in fluid/: a function is read as a whole, equations and all
MAX_CONSTRUCTOR_PARAMETERS = 12  # besides self; the rest is a scheme's config dataclass


def test_fluid_functions_and_constructors_stay_small() -> None:
    too_long, too_wide = [], []
    for path in sorted((REPO / "fluid").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.FunctionDef):
                continue
            where = f"{path.name}:{node.lineno} {node.name}"
            if node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES:
                too_long.append(where)
            args = node.args
            count = len(args.posonlyargs) + len(args.args) + len(args.kwonlyargs)
            count -= bool(args.args) and args.args[0].arg == "self"
            if node.name in ("__init__", "Liquid") and count > MAX_CONSTRUCTOR_PARAMETERS:
                too_wide.append(f"{where} ({count} parameters)")
    assert not too_long, f"over {MAX_FUNCTION_LINES} lines: {too_long}"
    assert not too_wide, f"over {MAX_CONSTRUCTOR_PARAMETERS} parameters: {too_wide}"
