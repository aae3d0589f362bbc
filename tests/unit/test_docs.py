"""Every "design §n" cited in the code and docs names a section that exists in docs/design.md, and
nothing cites a document that is not in the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CITE = re.compile(r"design §\s?(\d+(?:\.\d+)?)")
HEADING = re.compile(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", re.M)
SOURCES = ("marscoax_base", "sitl", "autopilot", "gcs_tools", "tests", "benchmarks", "missions", "docs")


def _files() -> list[Path]:
    out = [ROOT / "README.md"]
    for d in SOURCES:
        out += [p for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".md") and "__pycache__" not in p.parts]
    return out


def test_design_sections_parse() -> None:
    sections = set(HEADING.findall((ROOT / "docs" / "design.md").read_text()))
    assert {"1", "3.4", "5.2", "9"} <= sections


def test_every_design_citation_exists() -> None:
    sections = set(HEADING.findall((ROOT / "docs" / "design.md").read_text()))
    missing = []
    for path in _files():
        for m in CITE.finditer(path.read_text(errors="replace")):
            if m.group(1).rstrip(".") not in sections:
                missing.append(f"{path.relative_to(ROOT)}: design §{m.group(1)}")
    assert not missing, missing


def test_no_citation_of_documents_outside_the_repository() -> None:
    outside = re.compile(r"\bDESIGN(\.md)?\s?§|\bPEERS\.md\b|shared/DESIGN")
    bad = [str(p.relative_to(ROOT)) for p in _files() if p.name != "test_docs.py" and outside.search(p.read_text())]
    assert not bad, bad
