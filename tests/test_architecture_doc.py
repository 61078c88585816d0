"""docs/architecture.md names every module of fluid/, fmb_tasks/ and policies/."""

from __future__ import annotations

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
