"""The documents hold: every link in README.md, ARCHITECTURE.md and docs/ leads to a file (and
heading) that exists, and the equations index names functions and tests that exist — so a
moved section or a renamed test breaks here, not for a reader."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", ROOT / "ARCHITECTURE.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(doc: Path) -> set[str]:
    return {_slug(line.lstrip("#")) for line in doc.read_text().splitlines()
            if line.startswith("#")}


@pytest.mark.parametrize("doc", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_leads_somewhere(doc: Path) -> None:
    broken = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"[a-z]+:", target):  # http:, mailto: — not checked offline
            continue
        path, _, anchor = target.partition("#")
        dest = (doc.parent / path).resolve() if path else doc
        if not dest.exists() or (anchor and dest.suffix == ".md"
                                 and anchor not in _anchors(dest)):
            broken.append(target)
    assert not broken, f"{doc.name}: {broken}"


def test_the_readme_is_a_front_door() -> None:
    """About a hundred lines: what it is, the two commands, the validation summary, links."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 120
    assert ".venv/bin/gaitdash" in text and ".venv/bin/pytest" in text
    assert "Not validated" in text


def _test_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}


def test_the_equations_index_names_real_functions_and_tests() -> None:
    text = (ROOT / "docs" / "method.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| Eq") or ln.startswith("| §")]
    assert len(rows) >= 11  # Eqs. 1–11 and the agreement
    tests = re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", "\n".join(rows))
    functions = re.findall(r"`(fusion\.[\w.]+)`", "\n".join(rows))
    assert tests and functions
    missing = [f"{f}::{t}" for f, t in tests if t not in _test_names(ROOT / f)]
    assert not missing, missing
    for dotted in functions:
        module, _, name = dotted.rpartition(".")
        assert hasattr(importlib.import_module(module), name), dotted
