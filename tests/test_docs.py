"""docs/derivations.md: every citation of it in the code resolves to one of its headings.

Comments cite sections as "derivations §7.2" (and, before the rename, "SPEC 7.2", "SPEC section 5",
"SPEC sections 3-6, 9, 12", "SPEC 7.2, T8"); T-numbers are rows of the typo table of §13.
"""
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "derivations.md"

NUM = r"(?:\d+(?:\.\d+)*|T\d+)"
ITEM = rf"§?{NUM}(?:\s*[-–]\s*§?{NUM})?"
CITE = re.compile(rf"\b(?:SPEC|derivations)(?:\s+|-)§{{0,2}}\s*(?:sections?\s+)?§{{0,2}}\s*"
                  rf"({ITEM}(?:\s*(?:,|and|&)\s*{ITEM})*)")
#: any mention that looks like a citation (each must parse as one)
MENTION = re.compile(r"\bSPEC\b(?!IAL)|\bderivations\s*§")


def headings(text):
    """Section numbers of the headings (``## 7.`` / ``### 7.3``) and the T-labels of §13's table."""
    nums = set(re.findall(r"^#{2,4}\s+(\d+(?:\.\d+)*)\.?\s", text, re.M))
    nums |= set(re.findall(r"^\|\s*(T\d+)\s*\|", text, re.M))
    return nums


def cited(text):
    """Every section number (and T-label) that ``text`` cites, ranges expanded."""
    out = set()
    for m in CITE.finditer(text):
        for item in re.findall(ITEM, m.group(1)):
            parts = [p.strip().lstrip("§") for p in re.split(r"[-–]", item)]
            if len(parts) == 2 and parts[0].isdigit() and parts[1].isdigit():
                out.update(str(k) for k in range(int(parts[0]), int(parts[1]) + 1))
            else:
                out.update(parts)
    return out


def test_parser_reads_every_citation_form():
    text = ("(SPEC 7.2, T8) SPEC section 5. SPEC sections 3-6, 9, 12 and SPEC 8.1-8.2; "
            "SPEC sections 3 and 12.1; derivations §11.1 and derivations §§2-3; SPEC 12.4. SPEC-1 exp; "
            "derivations §section 10")
    assert cited(text) == {"7.2", "T8", "5", "3", "4", "6", "9", "12", "8.1", "8.2", "12.1", "11.1", "2", "12.4",
                           "1", "10"}


def test_a_missing_section_is_detected():
    doc = "## 1. Conventions\n### 7.2 Eigenvalues\n| T8 | x |\n"
    assert cited("see derivations §7.3 and SPEC 7.2, T8") - headings(doc) == {"7.3"}


def test_derivations_document_exists_and_has_the_cited_sections():
    doc = DOC.read_text(encoding="utf-8")
    have = headings(doc)
    # the numbering follows the reconstruction that the code was written against
    for n in [str(k) for k in range(1, 19)] + ["7.1", "7.2", "7.3", "8.1", "8.2", "8.3", "8.4", "11.1", "11.2",
                                                 "12.1", "12.2", "12.3", "12.4"] + [f"T{k}" for k in range(1, 19)]:
        assert n in have, n


@pytest.mark.parametrize("folder", ["src", "tests"])
def test_every_citation_in_the_code_resolves(folder):
    have = headings(DOC.read_text(encoding="utf-8"))
    missing, unparsed = {}, {}
    for p in sorted((ROOT / folder).rglob("*.py")):
        if p.name == "test_docs.py":
            continue
        text = p.read_text(encoding="utf-8")
        lost = cited(text) - have
        if lost:
            missing[str(p.relative_to(ROOT))] = sorted(lost)
        starts = {m.start() for m in CITE.finditer(text)}
        odd = [text[m.start():m.start() + 30] for m in MENTION.finditer(text) if m.start() not in starts]
        if odd:
            unparsed[str(p.relative_to(ROOT))] = odd
    assert not missing, f"citations with no heading in docs/derivations.md: {missing}"
    assert not unparsed, f"mentions that are not a citation of a section: {unparsed}"


@pytest.mark.parametrize("folder", ["src", "tests", "examples"])
def test_the_code_cites_only_the_document_it_ships(folder):
    """No citation of the rebuilt specification (SPEC.md, not shipped) is left: only derivations §N."""
    left = {}
    for p in sorted((ROOT / folder).rglob("*")):
        if p.suffix not in (".py", ".toml", ".ipynb") or p.name == "test_docs.py" or "__pycache__" in p.parts:
            continue
        hits = [m.start() for m in re.finditer(r"\bSPEC\b(?!IAL)", p.read_text(encoding="utf-8"))]
        if hits:
            left[str(p.relative_to(ROOT))] = len(hits)
    assert not left, f"citations of a document the project does not ship: {left}"
