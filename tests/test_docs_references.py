"""Every reference a newcomer may follow resolves inside the repository.

* "DESIGN §n" / "DESIGN §n.m" (also lists "§4, §6" and ranges "§6.4-5"), anywhere in the
  repository's text files, names a numbered heading of docs/design.md; so does a bare "§n"
  with an Arabic number (the paper's sections are Roman: "paper §IV-C"), unless the line cites
  another named work.
* docs/design.md numbers its sections 1..10 in order, and each section's subsections n.1, n.2, …
* Every relative link and image of README.md and docs/*.md points to an existing file inside
  the repository, and to an existing heading when it has an anchor.
* Every ``docs/<page>.md`` named in code or docs exists, and every upper-case document named
  (``HELPERS.md``, ``STYLE.md`` …) is one the repository has.

Each checker is a plain function of text, so the last tests feed it bogus references and check
it reports them.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DESIGN = REPO / "docs" / "design.md"
SELF = Path(__file__).resolve()

#: Text files scanned for references (by suffix); generated and vendored folders are skipped.
SUFFIXES = {".py", ".md", ".json", ".html", ".js", ".css", ".toml", ".yml", ".yaml", ".ini"}
SKIP_DIRS = {"node_modules", "__pycache__", "build", "dist", "demo_out"}

#: Lines citing another work's numbered sections (not this repository's design).
EXTERNAL_CITATIONS = ("Rajamani",)

_ITEM = r"§\s*\d+(?:\.\d+)*(?:\s*[-–]\s*\d+)?"
DESIGN_REF = re.compile(rf"DESIGN\s*({_ITEM}(?:\s*(?:,|and|&)\s*{_ITEM})*)")
ITEM = re.compile(r"§\s*(\d+)((?:\.\d+)*)(?:\s*[-–]\s*(\d+))?")
#: An Arabic section number not glued to a word, a dot or another § (Roman numerals: paper).
BARE_REF = re.compile(r"(?<![\w.§])" + _ITEM)
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
NUMBERED = re.compile(r"^(\d+(?:\.\d+)*)\.?\s+\S")
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
DOCS_PAGE = re.compile(r"(?<![\w/.-])docs/([\w-]+\.md)(#[\w-]+)?")
#: An upper-case document, with the path it is named with (``../shared/DESIGN.md``).
UPPER_DOC = re.compile(r"(?<![\w/.-])((?:\.{1,2}/|[\w-]+/)*[A-Z][A-Z0-9_-]*\.md)\b")


def text_files(root: Path = REPO) -> Iterator[Path]:
    """The repository's text files, without hidden, generated or vendored folders."""
    for folder, dirs, files in os.walk(root):
        # Pruned in place, so os.walk never descends into .venv or node_modules.
        dirs[:] = sorted(
            d for d in dirs if not (d.startswith(".") or d in SKIP_DIRS or d.endswith(".egg-info"))
        )
        for name in sorted(files):
            if Path(name).suffix in SUFFIXES:
                yield Path(folder) / name


def read(path: Path) -> str:
    # JSON files spell § as \u00a7 (fit.schema.json); read it as the character it is.
    return path.read_text(encoding="utf-8").replace("\\u00a7", "§")


def expand(ref: str) -> list[str]:
    """Section numbers of one reference list: "§4, §6.4-5" -> ["4", "6.4", "6.5"]."""
    out = []
    for major, minors, upto in ITEM.findall(ref):
        number = major + minors
        if not upto:
            out.append(number)
            continue
        head, _, first = number.rpartition(".")
        out += [f"{head}.{k}" if head else str(k) for k in range(int(first), int(upto) + 1)]
    return out


def strip_code(markdown: str) -> str:
    """Markdown without fenced code blocks (links inside them are not links)."""
    return re.sub(r"^(```|~~~).*?^\1[^\n]*$", "", markdown, flags=re.S | re.M)


def headings(markdown: str) -> list[tuple[int, str]]:
    """(level, text) of every ATX heading outside fenced code."""
    out = []
    for line in strip_code(markdown).splitlines():
        m = HEADING.match(line)
        if m:
            out.append((len(m.group(1)), m.group(2)))
    return out


def slug(text: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation and symbols dropped, spaces -> -."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    """Anchors GitHub gives the headings of a page (repeats get -1, -2, …), plus HTML ids."""
    seen: dict[str, int] = {}
    out = set()
    for _, text in headings(markdown):
        base = slug(text)
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    out |= set(re.findall(r"<a\s+(?:id|name)=\"([^\"]+)\"", markdown))
    return out


def design_sections(markdown: str) -> list[str]:
    """Numbers of the numbered headings of the design page, in order ("1", "6.3", …)."""
    out = []
    for _, text in headings(markdown):
        m = NUMBERED.match(text)
        if m:
            out.append(m.group(1))
    return out


def unresolved_design_refs(text: str, sections: set[str]) -> list[str]:
    """Every DESIGN or bare Arabic § reference of ``text`` naming no section (with its line)."""
    bad = []
    for lineno, line in enumerate(text.splitlines(), 1):
        refs = [m.group(1) for m in DESIGN_REF.finditer(line)]
        if not any(c in line for c in EXTERNAL_CITATIONS):
            refs += BARE_REF.findall(DESIGN_REF.sub("", line))
        for ref in refs:
            bad += [f"line {lineno}: §{n}" for n in expand(ref) if n not in sections]
    return bad


def broken_links(page: Path, root: Path = REPO) -> list[str]:
    """Relative links and images of a Markdown page whose file or anchor does not exist."""
    markdown = page.read_text(encoding="utf-8")
    body = re.sub(r"`[^`\n]*`", "", strip_code(markdown))  # code spans are not links
    bad = []
    for target in LINK.findall(body):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto: …
            continue
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        if not dest.is_relative_to(root.resolve()):
            bad.append(f"{target}: outside the repository")
        elif not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest.read_text("utf-8")):
            bad.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
    return bad


def missing_documents(text: str, root: Path = REPO) -> list[str]:
    """``docs/<page>.md[#anchor]`` and upper-case ``NAME.md`` mentions the repository lacks."""
    bad = []
    for name, anchor in DOCS_PAGE.findall(text):
        page = root / "docs" / name
        if not page.exists():
            bad.append(f"docs/{name}: no such page")
        elif anchor and anchor[1:] not in anchors(page.read_text(encoding="utf-8")):
            bad.append(f"docs/{name}{anchor}: no such heading")
    for name in UPPER_DOC.findall(text):
        dest = (root / name).resolve()
        if not (dest.is_relative_to(root.resolve()) and dest.exists()):
            bad.append(f"{name}: not in the repository")
    return bad


# --- the repository -----------------------------------------------------------------------------


def test_design_numbers_sections_1_to_10_with_consecutive_subsections():
    numbers = design_sections(DESIGN.read_text(encoding="utf-8"))
    top = [n for n in numbers if "." not in n]
    assert top == [str(k) for k in range(1, 11)]
    for section in top:
        subs = [int(n.split(".")[1]) for n in numbers if n.startswith(f"{section}.")]
        assert subs == list(range(1, len(subs) + 1)), f"§{section} subsections {subs}"
    assert all(n.count(".") <= 1 for n in numbers), "only one level of subsections"


def test_design_says_what_the_references_mean():
    intro = DESIGN.read_text(encoding="utf-8").split("\n## ", 1)[0]
    assert '"DESIGN §n"' in intro and "section *n* of docs/design.md" in intro


def test_every_design_reference_resolves():
    sections = set(design_sections(DESIGN.read_text(encoding="utf-8")))
    bad = []
    for path in text_files():
        if path == SELF:  # its own checks below quote bogus references on purpose
            continue
        bad += [
            f"{path.relative_to(REPO)} {b}" for b in unresolved_design_refs(read(path), sections)
        ]
    assert not bad, "references to sections docs/design.md lacks:\n" + "\n".join(bad)


def test_the_code_cites_the_design_page():
    # The scan above is only worth something if it sees the references (about 80 of them).
    cited = sum(len(DESIGN_REF.findall(read(p))) for p in text_files() if p != DESIGN)
    assert cited >= 50


@pytest.mark.parametrize(
    "page",
    [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))],
    ids=lambda p: str(p.relative_to(REPO)),
)
def test_markdown_links_resolve(page):
    assert not broken_links(page), "\n".join(broken_links(page))


def test_documents_named_anywhere_exist():
    bad = []
    for path in text_files():
        if path == SELF:
            continue
        bad += [f"{path.relative_to(REPO)}: {b}" for b in missing_documents(read(path))]
    assert not bad, "\n".join(bad)


def test_readme_links_the_design_page():
    assert "(docs/design.md)" in (REPO / "README.md").read_text(encoding="utf-8")


# --- the checkers catch what they are for ---------------------------------------------------


def test_reference_checker_reports_bogus_sections():
    sections = {"1", "4", "6", "6.3", "6.4", "6.5", "10"}
    text = (
        "ok: DESIGN §4, §6.3 and §10; DESIGN §6.4-5; the §10 payload; paper §IV-C\n"
        "bad: DESIGN §11\n"
        "bad: see DESIGN §6.8 and DESIGN §4, §7\n"
        "bad range: DESIGN §6.4-6\n"
        "bare: the §12 set\n"
        "Rajamani, Vehicle Dynamics and Control, §2.2\n"
    )
    assert unresolved_design_refs(text, sections) == [
        "line 2: §11",
        "line 3: §6.8",
        "line 3: §7",
        "line 4: §6.6",
        "line 5: §12",
    ]


def test_expand_reads_lists_and_ranges():
    assert expand("§4, §6, §10") == ["4", "6", "10"]
    assert expand("§6.4-5") == ["6.4", "6.5"]
    assert expand("§2–3") == ["2", "3"]


def test_slugs_follow_github():
    assert slug("Survey under load, hardened") == "survey-under-load-hardened"
    assert slug("Canonical table (DESIGN §3)") == "canonical-table-design-3"
    assert slug("6.3 Feature selection") == "63-feature-selection"
    assert slug("Definitions of the paper's ten") == "definitions-of-the-papers-ten"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n") == {"a", "a-1"}


def test_link_checker_reports_missing_files_and_anchors(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other\n## Real heading\n", encoding="utf-8")
    (tmp_path / "docs" / "fig.png").write_bytes(b"")
    page = tmp_path / "docs" / "page.md"
    page.write_text(
        "# Page\n"
        "[fine](other.md#real-heading) ![fig](fig.png) [self](#page) [web](https://x.org/a)\n"
        "[gone](missing.md) ![no figure](figures/none.png) [bad anchor](other.md#nope)\n"
        "[escape](../../outside.md) [self bad](#nowhere)\n"
        "`[code](not-a-link.md)`\n"
        "```\n[fenced](also-not.md)\n```\n",
        encoding="utf-8",
    )
    assert broken_links(page, tmp_path) == [
        "missing.md: no such file",
        "figures/none.png: no such file",
        "other.md#nope: no heading with anchor #nope in other.md",
        "../../outside.md: outside the repository",
        "#nowhere: no heading with anchor #nowhere in page.md",
    ]


def test_document_checker_reports_foreign_documents(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("## Part one\n", encoding="utf-8")
    (tmp_path / "README.md").write_text("# R\n", encoding="utf-8")
    text = (
        "see docs/a.md, docs/a.md#part-one and README.md;\n"
        "the HELPERS.md contract, docs/b.md, docs/a.md#part-two, ../shared/DESIGN.md\n"
    )
    assert missing_documents(text, tmp_path) == [
        "docs/b.md: no such page",
        "docs/a.md#part-two: no such heading",
        "HELPERS.md: not in the repository",
        "../shared/DESIGN.md: not in the repository",
    ]
