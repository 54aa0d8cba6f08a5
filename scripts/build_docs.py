#!/usr/bin/env python3
"""Regenerate the generated parts of docs/ (today: the configuration reference in docs/configuration.md, from the
settings models' ``service.config.settings_reference()``).

``python scripts/build_docs.py`` rewrites them; ``--check`` exits 1 when a page is out of date (tests/test_docs.py).
Everything else in README.md and docs/ is plain hand-written Markdown.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

BLOCK = re.compile(r"(<!-- BEGIN (?P<name>[\w.-]+) [^\n]*-->\n)(?P<body>.*?)(<!-- END (?P=name) -->)", re.S)


def _settings_reference() -> str:
    from service.config import settings_reference

    return settings_reference()


# page -> {block name: function returning the block's Markdown}
GENERATED = {ROOT / "docs" / "configuration.md": {"settings_reference": _settings_reference}}


def render(page: Path, blocks: dict) -> str:
    text = page.read_text()
    found: set[str] = set()

    def fill(m: re.Match) -> str:
        name = m.group("name")
        if name not in blocks:
            return m.group(0)
        found.add(name)
        return m.group(1) + "\n" + blocks[name]().strip() + "\n\n" + m.group(4)

    out = BLOCK.sub(fill, text)
    missing = set(blocks) - found
    if missing:
        raise SystemExit(f"{page}: no <!-- BEGIN {sorted(missing)[0]} --> ... <!-- END --> block")
    return out


def main(argv: list[str]) -> int:
    stale = []
    for page, blocks in GENERATED.items():
        text = render(page, blocks)
        if text != page.read_text():
            stale.append(page)
            if "--check" not in argv:
                page.write_text(text)
    if "--check" in argv and stale:
        for page in stale:
            print(f"{page.relative_to(ROOT)} is out of date: run python scripts/build_docs.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
