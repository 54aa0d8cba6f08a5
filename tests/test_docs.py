"""The documentation: a short README that starts with the two commands, linked Markdown pages under docs/ whose
every relative link and #anchor resolves (GitHub's heading anchors), and a configuration reference that is
generated from the settings models and current."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest
from markdown_it import MarkdownIt

from tests.conftest import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
README_MAX_LINES = 250


def _tokens(path: Path):
    return MarkdownIt("commonmark").enable("table").parse(path.read_text())


def github_anchor(text: str) -> str:
    """GitHub's heading id (github-slugger): lower case, punctuation other than '-' and '_' dropped, spaces -> '-'."""
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    out: set[str] = set()
    seen: dict[str, int] = {}
    toks = _tokens(path)
    for i, tok in enumerate(toks):
        if tok.type != "heading_open":
            continue
        text = "".join(c.content for c in toks[i + 1].children or [] if c.type in ("text", "code_inline"))
        slug = github_anchor(text)
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


def links(path: Path) -> list[str]:
    """Every link and image target in the page (code spans and code blocks are not links)."""
    out = []
    for tok in _tokens(path):
        for child in tok.children or []:
            if child.type == "link_open":
                out.append(child.attrs["href"])
            elif child.type == "image":
                out.append(child.attrs["src"])
    return out


def test_readme_starts_with_the_two_commands_and_is_short():
    text = (REPO / "README.md").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("bash scripts/")]
    assert lines[:2] and lines[0].startswith("bash scripts/demo.sh") and lines[1].startswith("bash scripts/test.sh")
    assert text.index("bash scripts/demo.sh") < 200, "the two commands come first"
    for script in ("scripts/demo.sh", "scripts/test.sh", ".ci/run"):
        assert (REPO / script).is_file()
    assert "scripts/test.sh" in (REPO / ".ci" / "run").read_text()
    n = len(text.splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail to docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_and_anchor_resolves(page):
    bad = []
    for href in links(page):
        parts = urlsplit(href)
        if parts.scheme or parts.netloc:
            continue  # another host: not checked (offline tests)
        target = (page.parent / unquote(parts.path)).resolve() if parts.path else page
        if not target.exists():
            bad.append(f"{href}: no such file")
            continue
        if parts.fragment and target.suffix == ".md" and parts.fragment not in anchors(target):
            bad.append(f"{href}: no heading #{parts.fragment} in {target.relative_to(REPO)}")
    assert not bad, f"{page.relative_to(REPO)}: " + "; ".join(bad)


def test_every_docs_page_is_in_the_index():
    index = REPO / "docs" / "README.md"
    linked = {(index.parent / urlsplit(h).path).resolve() for h in links(index) if not urlsplit(h).scheme}
    missing = [p.relative_to(REPO) for p in PAGES if p.parent != REPO and p != index and p not in linked]
    assert not missing, f"pages not listed in docs/README.md: {missing}"


def test_github_anchor_rules():
    assert github_anchor("`semslam replay`: the robot side") == "semslam-replay-the-robot-side"
    assert github_anchor("Place segmentation: the thesis resolver") == "place-segmentation-the-thesis-resolver"
    assert github_anchor("`[[ingest.ros2]]` (one table per topic)") == "ingestros2-one-table-per-topic"


def test_configuration_reference_is_generated_and_current():
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "build_docs.py"), "--check"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
