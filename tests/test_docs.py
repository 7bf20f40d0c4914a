"""The user guide holds together: every relative link of README.md and docs/*.md points at a file of
the repository, and every figure a page shows exists and is made by docs/figures/make_figures.py."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _links(page: Path):
    return [m.group(1) for m in LINK.finditer(page.read_text()) if not re.match(r"[a-z]+:", m.group(1))]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    missing = [t for t in _links(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


def test_every_figure_shown_is_made_by_the_script():
    script = (ROOT / "docs" / "figures" / "make_figures.py").read_text()
    shown = {t for page in PAGES for t in _links(page) if t.endswith(".png")}
    assert shown, "no figure found in the guide"
    for t in shown:
        stem = Path(t).stem
        # a figure function writes NAME.png; one function may write several (paper_kn -> paper_kn1, paper_kn5)
        assert f'"{stem}"' in script or f"def {stem}(" in script, f"{t}: not made by docs/figures/make_figures.py"
