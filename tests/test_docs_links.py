"""Every link in README.md and docs/*.md leads somewhere: a relative target names a file
that exists (relative to the page's folder), and an ``#anchor`` into a Markdown page (the
same page included) names one of its headings by GitHub's slug rule."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# [text](target) and ![alt](target), with an optional "title"; the text holds no "]".
LINK = re.compile(r'!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
INLINE_CODE = re.compile(r"(`+)(.+?)\1")
EXTERNAL = ("http://", "https://", "mailto:")


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out, fenced = [], False
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            out.append((number, line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: link markup reduced to its text, lowercase,
    everything but letters, digits, '_', '-' and spaces dropped, spaces to '-'."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading's slug in ``page``, repeated headings numbered as GitHub does."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(page.read_text(encoding="utf-8")):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(page: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link and image outside code."""
    out = []
    for number, line in prose_lines(page.read_text(encoding="utf-8")):
        line = INLINE_CODE.sub("", line)
        out.extend((number, m.group(1)) for m in LINK.finditer(line))
    return out


def broken_links(files: list[Path], root: Path = ROOT) -> list[str]:
    """One line per link whose file or heading does not exist."""
    problems, cache = [], {}
    for page in files:
        where = page.relative_to(root) if page.is_relative_to(root) else page
        for number, target in links(page):
            if target.startswith(EXTERNAL):
                continue
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / path_part).resolve() if path_part else page
            if not dest.exists():
                problems.append(f"{where}:{number}: {target}: no such file {path_part}")
                continue
            if anchor and dest.suffix == ".md":
                if dest not in cache:
                    cache[dest] = anchors(dest)
                if anchor not in cache[dest]:
                    problems.append(f"{where}:{number}: {target}: no heading #{anchor} "
                                    f"in {dest.name}")
    return problems


def test_every_link_in_the_readme_and_docs_leads_to_a_file_and_heading():
    assert (ROOT / "README.md").is_file() and len(pages()) > 1
    problems = broken_links(pages())
    assert not problems, f"{len(problems)} broken links:\n" + "\n".join(problems)


def test_the_pages_have_links_to_check():
    # a parser that found nothing would pass the test above vacuously
    readme = [t for _, t in links(ROOT / "README.md")]
    assert "docs/img/demo-indoor.jpg" in readme
    assert any(t.startswith("docs/results.md") for t in readme)


def test_slugs_follow_githubs_rule():
    assert slug("The back half (Secs. 3.3-3.4)") == "the-back-half-secs-33-34"
    assert slug("The range-only baseline (`--segmenter range`)") == \
        "the-range-only-baseline---segmenter-range"
    assert slug("Training (`smallobstacle train`)") == "training-smallobstacle-train"
    assert slug("APF gains (`planning.mu_a / mu_r`)") == "apf-gains-planningmu_a--mu_r"


def test_a_broken_file_or_anchor_is_reported_with_every_other(tmp_path):
    (tmp_path / "other.md").write_text("# Other page\n\n## A section, here\n")
    (tmp_path / "page.md").write_text(
        "# Page\n\n## Same heading\n\n## Same heading\n\n"
        "[ok](other.md#a-section-here) [ok](#same-heading-1) [ok](https://x.y/#z)\n"
        "![missing](img/none.png) [bad anchor](other.md#nowhere)\n"
        "[bad here](#no-such-heading) `[not a link](nowhere.md)`\n"
        "```\n[in code](nowhere.md)\n# not a heading\n```\n[bad](#not-a-heading)\n")
    problems = broken_links([tmp_path / "page.md"], root=tmp_path)
    assert len(problems) == 4, problems
    assert "page.md:8: img/none.png: no such file img/none.png" in problems
    assert any("other.md#nowhere" in p for p in problems)
    assert any("#no-such-heading" in p for p in problems)
    assert any("#not-a-heading" in p for p in problems)
