"""The repository documents itself: every cited document is in the clone, every path a doc
names exists, and docs/equations.md maps each of the paper's equations (1)–(40) to code
that exists.

Pure file reads (no imports of the project), so this runs in well under a second.
"""

from __future__ import annotations

import ast
import functools
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
THIS = Path(__file__).resolve()

# Top-level folders whose paths a document may name (a backticked `ams_fc/...` is a claim
# that the file is in the repository).
_REPO_DIRS = ("ams_common", "ams_fc", "config", "docs", "mavlink_bridge", "sim_plant", "tests",
              "tools")  # fmt: skip
_SKIP_DIRS = {".git", ".venv", "venv", "out", "build", "dist", "__pycache__", ".hypothesis",
              ".pytest_cache", ".ruff_cache"}  # fmt: skip
_TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".yaml", ".yml", ".json", ""}

# The project's documents once lived outside the repository under these names.
_OUTSIDE = re.compile(r"(?<![\w.-])shared/|(?<!docs/)(?<![\w.-])"
                      r"(?:conventions|errata|scenarios|architecture|px4-notes)\.md")  # fmt: skip
_DOC_PATH = re.compile(r"(?<![\w./-])docs/[\w.-]+\.md")
_ERRATA_CITE = re.compile(r"\berrata (\d+)(?:\s*[–-]\s*(\d+))?")
_N_ERRATA = 10


@functools.cache
def tracked_files() -> tuple[Path, ...]:
    """The repository's text files: git's list in a checkout, else a walk of the tree."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=30
        ).stdout.decode()
        paths = [ROOT / p for p in out.split("\0") if p]
    except (OSError, subprocess.SubprocessError):
        paths = [
            p
            for p in ROOT.rglob("*")
            if p.is_file() and not _SKIP_DIRS.intersection(p.relative_to(ROOT).parts)
        ]
    return tuple(p for p in paths if p.suffix in _TEXT_SUFFIXES and p.is_file())


def _text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return None


def _hits(pattern: re.Pattern[str]) -> list[str]:
    found = []
    for path in tracked_files():
        if path == THIS:
            continue
        text = _text(path)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            for m in pattern.finditer(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {m.group(0)!r} in {line.strip()!r}")
    return found


@pytest.mark.parametrize(
    ("line", "outside"),
    [
        ("frames (conventions.md)", True),
        ("see shared/spec/scenarios.md", True),
        ("`errata.md` item 4", True),
        ("(architecture.md rates)", True),
        ("frames (docs/conventions.md)", False),
        ("see `docs/errata.md` item 4", False),
        ("shared_memory.md, unshared/x", False),
    ],
)
def test_the_outside_citation_pattern(line, outside):
    assert bool(_OUTSIDE.search(line)) is outside


def test_no_file_cites_a_document_outside_the_repository():
    assert _hits(_OUTSIDE) == []


def test_every_cited_docs_file_exists():
    missing = [h for h in _hits(_DOC_PATH) if not (ROOT / h.split("'")[1]).is_file()]
    assert missing == []


def test_every_errata_citation_names_an_item_of_docs_errata():
    text = (DOCS / "errata.md").read_text(encoding="utf-8")
    items = [int(n) for n in re.findall(r"^## (\d+)\. ", text, flags=re.M)]
    assert items == list(range(1, _N_ERRATA + 1))
    bad = []
    for hit in _hits(_ERRATA_CITE):
        for m in _ERRATA_CITE.finditer(hit.split(": ", 1)[1]):
            if not all(1 <= int(g) <= _N_ERRATA for g in m.groups() if g):
                bad.append(hit)
    assert bad == []


# -- paths named by the docs ------------------------------------------------------------------

_MD_LINK = re.compile(r"\]\(([^)\s]+)\)")
_CODE_SPAN = re.compile(r"`([^`\s]+)`")


def _repo_path_of(token: str) -> str | None:
    """The repository path a doc's code span or link names, without ``:symbol`` or
    ``::test``; None if it names no repository path."""
    token = token.split("#", 1)[0]
    if "://" in token or not token.startswith(tuple(d + "/" for d in _REPO_DIRS)):
        return None
    path = token.split(":", 1)[0]
    if "<" in path or "{" in path:  # a pattern such as out/<run>/metrics.json
        return None
    return path


def _docs() -> list[Path]:
    return sorted(DOCS.glob("*.md"))


@pytest.mark.parametrize("doc", _docs(), ids=lambda p: p.name)
def test_every_repository_path_in_a_doc_resolves(doc):
    text = doc.read_text(encoding="utf-8")
    missing = []
    for m in _MD_LINK.finditer(text):
        target = m.group(1).split("#", 1)[0]
        external = not target or "://" in target or target.startswith("mailto:")
        if not external and not ((doc.parent / target).exists() or (ROOT / target).exists()):
            missing.append(target)
    for m in _CODE_SPAN.finditer(text):
        path = _repo_path_of(m.group(1))
        if path is not None and not any(ROOT.glob(path)):
            missing.append(m.group(1))
    assert missing == []


# -- symbols named by the docs ----------------------------------------------------------------

# `path.py:name`, `path.py:Class.method`, `tests/x.py::test_name`, and `::test_name` for
# another test of the file named last
_SYMBOL = re.compile(r"`((?:" + "|".join(_REPO_DIRS) + r")/[\w/]+\.py)?(::?)([\w.]+)`")


@functools.cache
def _definitions(path: Path) -> frozenset[str]:
    """Top-level names and ``Class.member`` names defined in a Python file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
            if isinstance(node, ast.ClassDef):
                for member in node.body:
                    if isinstance(member, ast.FunctionDef | ast.AsyncFunctionDef):
                        names.add(f"{node.name}.{member.name}")
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
    return frozenset(names)


def _symbols(doc: Path) -> list[tuple[str, str]]:
    found, last = [], None
    for m in _SYMBOL.finditer(doc.read_text(encoding="utf-8")):
        file, sep, symbol = m.groups()
        if file is None and sep == "::":
            file = last
        if file is not None:
            found.append((file, symbol))
            last = file
    return found


# Every doc's code references are checked; the three that exist to point into the code must
# have some (a regex that matched nothing would make this test vacuous).
@pytest.mark.parametrize(("name", "at_least"), [("equations.md", 40), ("errata.md", 30)])
def test_the_reference_docs_name_code(name, at_least):
    assert len(_symbols(DOCS / name)) >= at_least


@pytest.mark.parametrize("doc", _docs(), ids=lambda p: p.name)
def test_every_function_a_doc_names_exists(doc):
    missing = []
    for file, symbol in _symbols(doc):
        path = ROOT / file
        if not path.is_file() or symbol not in _definitions(path):
            missing.append(f"{file}:{symbol}")
    assert missing == []


def test_equations_md_lists_every_equation_of_the_paper_once():
    text = (DOCS / "equations.md").read_text(encoding="utf-8")
    listed = [int(n) for n in re.findall(r"^- eq\. \((\d+)\) — ", text, flags=re.M)]
    assert listed == list(range(1, 41))


def test_equations_md_names_code_or_says_why_not_for_every_equation():
    text = (DOCS / "equations.md").read_text(encoding="utf-8")
    entries = re.split(r"^- (?=eq\. \(\d+\) — )", text, flags=re.M)[1:]
    assert len(entries) == 40
    for entry in entries:
        assert re.search(r"`[\w/]+\.py:", entry) or "no code" in entry, entry
