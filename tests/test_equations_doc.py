"""docs/equations.md, the equation map: its symbols resolve, its ids are well formed and unique, and every
equation citation in the code is prefixed with its paper and names an id of the map.

Each check is a function returning a list of problems, so that :func:`test_checks_report_violations` can
feed it hand-made violations and prove that it would fail for real.
"""

from __future__ import annotations

import importlib
import re
from collections import Counter
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "equations.md"

PAPERS = {"AN": 15, "TM": 7, "VGM": 4, "SR": 4}
"""Prefix -> number of numbered equations in that seed paper (all of them must be in the map)."""
_PREFIXES = "|".join(PAPERS)
_NAMED = "/".join(f"{p}-" for p in PAPERS)

ID_RE = re.compile(rf"^({_PREFIXES})-Eq\. ([1-9]\d*)$")
SYMBOL_RE = re.compile(r"`(autonav(?:\.\w+)+)`")
CITATION_RE = re.compile(r"\b([A-Za-z]+)-Eq\.\s*(\d+)(?:\s*[-–]\s*(\d+))?")
UNPREFIXED_RE = re.compile(r"(?<![\w-])(?:Eqs?\.?|Equations?)\s*\(?\d")
SECTION_RE = re.compile(rf"^##\s+.*\(({_PREFIXES})\)\s*$")


# -- parsing ----------------------------------------------------------------------------------------------
def table_rows(doc: str) -> list[tuple[str, int, list[str]]]:
    """``(section prefix, line number, cells)`` of every data row of a table under a paper's ``## ... (XX)``."""
    rows: list[tuple[str, int, list[str]]] = []
    section: str | None = None
    for lineno, line in enumerate(doc.splitlines(), start=1):
        if line.startswith("#"):
            match = SECTION_RE.match(line)
            section = match.group(1) if match else None
            continue
        if section is None or not line.lstrip().startswith("|"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == "Id" or all(set(c) <= set("-: ") for c in cells):
            continue  # header or separator
        rows.append((section, lineno, cells))
    return rows


def doc_ids(doc: str) -> set[str]:
    return {cells[0] for _, _, cells in table_rows(doc) if ID_RE.match(cells[0])}


def citations(text: str) -> list[tuple[int, str, str]]:
    """``(line, prefix, id)`` of every prefixed citation in ``text``; a range ``XX-Eq. 4-8`` gives each id."""
    out = []
    for match in CITATION_RE.finditer(text):
        line = text.count("\n", 0, match.start()) + 1
        prefix, first, last = match.group(1), int(match.group(2)), match.group(3)
        numbers = range(first, int(last) + 1) if last is not None else [first]
        if last is not None and int(last) <= first:
            out.append((line, prefix, f"{prefix}-Eq. {first}-{last} (empty range)"))
            continue
        out.extend((line, prefix, f"{prefix}-Eq. {n}") for n in numbers)
    return out


# -- checks -----------------------------------------------------------------------------------------------
def resolve(symbol: str) -> object:
    """Import the longest module prefix of ``symbol`` and ``getattr`` down the rest (raises if it can't)."""
    parts = symbol.split(".")
    for i in range(len(parts), 0, -1):
        name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            missing = exc.name or ""
            if name != missing and not name.startswith(missing + "."):
                raise  # the module exists but one of *its* imports is missing: a real error
            continue  # no such module (or a parent is not a package): try a shorter prefix
        for attr in parts[i:]:
            obj = getattr(obj, attr)  # AttributeError names the missing link
        return obj
    raise ModuleNotFoundError(f"no module in {symbol!r}")


def symbol_problems(doc: str) -> list[str]:
    problems = []
    for symbol in sorted(set(SYMBOL_RE.findall(doc))):
        try:
            resolve(symbol)
        except (ImportError, AttributeError) as exc:
            problems.append(f"`{symbol}` does not resolve: {type(exc).__name__}: {exc}")
    return problems


def id_problems(doc: str) -> list[str]:
    problems = []
    seen: Counter[str] = Counter()
    for section, lineno, cells in table_rows(doc):
        ident = cells[0]
        match = ID_RE.match(ident)
        if not match:
            problems.append(f"line {lineno}: malformed id {ident!r} (want {_NAMED}Eq. N)")
            continue
        if match.group(1) != section:
            problems.append(f"line {lineno}: {ident} sits in the {section} table")
        seen[ident] += 1
        if len(cells) < 3 or not cells[1]:
            problems.append(f"line {lineno}: {ident} has no description")
        elif not (SYMBOL_RE.search(cells[-1]) or cells[-1].lower().startswith("not implemented")):
            problems.append(f"line {lineno}: {ident} names no `autonav.` symbol and is not 'not implemented'")
    problems += [f"{ident} appears {n} times" for ident, n in sorted(seen.items()) if n > 1]
    for prefix, count in PAPERS.items():
        want = {f"{prefix}-Eq. {n}" for n in range(1, count + 1)}
        have = {i for i in seen if i.startswith(f"{prefix}-")}
        problems += [f"{i} is missing from the map" for i in sorted(want - have)]
        problems += [f"{i} is not an equation of the paper" for i in sorted(have - want)]
    for line, _, ident in citations(doc):
        if ident not in seen:
            problems.append(f"line {line}: the map cites {ident}, which it does not list")
    return problems


def citation_problems(files: dict[str, str], ids: set[str]) -> list[str]:
    problems = []
    for name, text in sorted(files.items()):
        for line, prefix, ident in citations(text):
            if prefix not in PAPERS:
                problems.append(f"{name}:{line}: {ident}: unknown prefix {prefix!r} (use one of {_NAMED})")
            elif ident not in ids:
                problems.append(f"{name}:{line}: {ident} is not in docs/equations.md")
    return problems


def unprefixed_problems(files: dict[str, str]) -> list[str]:
    problems = []
    for name, text in sorted(files.items()):
        for match in UNPREFIXED_RE.finditer(text):
            line = text.count("\n", 0, match.start()) + 1
            problems.append(f"{name}:{line}: un-prefixed citation {match.group(0)!r} (write {_NAMED}Eq. N)")
    return problems


def _read(paths: list[Path]) -> dict[str, str]:
    return {str(p.relative_to(ROOT)): p.read_text(encoding="utf-8") for p in paths}


def package_files() -> dict[str, str]:
    return _read(sorted((ROOT / "autonav").rglob("*.py")))


def other_files() -> dict[str, str]:
    """Tests, benchmarks, docs and README: the same citation rules (this file and the map itself aside)."""
    paths = sorted((ROOT / "tests").rglob("*.py")) + sorted((ROOT / "benchmarks").rglob("*.py"))
    paths += sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]
    skip = {Path(__file__).resolve(), DOC.resolve()}
    return _read([p for p in paths if p.exists() and p.resolve() not in skip])


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


# -- the real checks --------------------------------------------------------------------------------------
def test_doc_symbols_resolve(doc: str) -> None:
    assert SYMBOL_RE.search(doc), "docs/equations.md names no `autonav.` symbol"
    problems = symbol_problems(doc)
    assert not problems, "\n".join(problems)


def test_doc_ids_unique_and_well_formed(doc: str) -> None:
    assert table_rows(doc), "docs/equations.md has no equation table"
    problems = id_problems(doc)
    assert not problems, "\n".join(problems)


def test_package_citations_are_in_doc(doc: str) -> None:
    files = package_files()
    assert sum(len(citations(t)) for t in files.values()) > 50, "expected the package's many citations"
    problems = citation_problems(files, doc_ids(doc))
    assert not problems, "\n".join(problems)


def test_no_unprefixed_citation_in_package() -> None:
    problems = unprefixed_problems(package_files())
    assert not problems, "\n".join(problems)


def test_tests_benchmarks_docs_citations(doc: str) -> None:
    files = other_files()
    problems = unprefixed_problems(files) + citation_problems(files, doc_ids(doc))
    assert not problems, "\n".join(problems)


# -- the checks catch what they should --------------------------------------------------------------------
BAD_DOC = """# Map

## Auto-Navigator (AN)

| Id | What it says | Implemented by |
| --- | --- | --- |
| AN-Eq. 1 | reward | `autonav.metrics.spl`, `autonav.metrics.no_such_function` |
| AN-Eq. 1 | twice | `autonav.no_such_module.thing` |
| AN-Eq 2 | no dot | `autonav.metrics.EpisodeMetrics.as_dict` |
| TM-Eq. 3 | wrong table | `autonav.metrics.spl` |
| AN-Eq. 4 | nothing named | somewhere |
| AN-Eq. 99 | not in the paper | not implemented: made up |

See also AN-Eq. 7.
"""


def test_checks_report_violations() -> None:
    symbols = symbol_problems(BAD_DOC)
    assert any("autonav.metrics.no_such_function" in p and "AttributeError" in p for p in symbols)
    assert any("autonav.no_such_module.thing" in p for p in symbols)
    assert not any("`autonav.metrics.spl`" in p or "EpisodeMetrics.as_dict" in p for p in symbols)

    ids = "\n".join(id_problems(BAD_DOC))
    for expected in ("AN-Eq. 1 appears 2 times", "malformed id 'AN-Eq 2'", "TM-Eq. 3 sits in the AN table",
                     "AN-Eq. 4 names no", "AN-Eq. 99 is not an equation", "AN-Eq. 15 is missing",
                     "VGM-Eq. 1 is missing", "cites AN-Eq. 7, which it does not list"):
        assert expected in ids, expected

    files = {
        "a.py": '"""Loss of Eq. 4; see Eq.(2) and Equation 3."""\nx = 1  # AN-Eq. 4 is fine\n',
        "b.py": "# TM-Eq. 1, AN-Eq. 4-6, XX-Eq. 2, VGM-Eq. 9, AN-Eq. 5-3\ny = torch.eq(a, b)\n",
    }
    unprefixed = unprefixed_problems(files)
    assert [p.split(": ")[0] for p in unprefixed] == ["a.py:1", "a.py:1", "a.py:1"], unprefixed
    cited = "\n".join(citation_problems(files, {"TM-Eq. 1", "AN-Eq. 4", "AN-Eq. 5"}))
    assert "b.py:1: AN-Eq. 6 is not in" in cited  # the end of a range is checked too
    assert "unknown prefix 'XX'" in cited and "VGM-Eq. 9 is not in" in cited and "empty range" in cited
    assert "TM-Eq. 1 is not" not in cited and "AN-Eq. 4 is not" not in cited
    assert [i for _, _, i in citations("AN-Eq. 11-12 and TM-Eq. 2–3")] == [
        "AN-Eq. 11", "AN-Eq. 12", "TM-Eq. 2", "TM-Eq. 3"]
