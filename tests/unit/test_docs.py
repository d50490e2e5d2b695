"""The README and the manual: the front door stays short, every link resolves inside the
repository (users do not have the project's design notes), and benchmark figures live in
BENCHMARKS.md only."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def test_readme_is_short_and_shows_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    assert "make demo" in text and "make test" in text


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_resolve_inside_the_repository(page):
    """Every relative link names a file of the checkout (anchors aside); no link leaves it
    (no http(s) link, no path above the checkout)."""
    for target in LINK.findall(page.read_text()):
        assert not re.match(r"[a-z]+://", target), f"{page.name}: external link {target}"
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.is_relative_to(ROOT), f"{page.name}: {target} leaves the repository"
        assert path.exists(), f"{page.name}: {target} does not exist"


@pytest.mark.parametrize("page", PAGES + [ROOT / "BENCHMARKS.md"], ids=lambda p: p.name)
def test_no_reference_outside_the_repository(page):
    """The design notes the project was built from (spec/*.md, shared/) are not shipped:
    the manual says things in its own words. No machine path either."""
    text = page.read_text()
    for bad in ("../shared", "MODEL.md", "CONTROL.md", "FMI.md", "ARCHITECTURE.md",
                "/work/"):
        assert bad not in text, f"{page.name} mentions {bad!r}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_benchmark_figures_only_in_benchmarks_md(page):
    """Timings (µs, ms per step, a real-time factor with a number) are measured by make bench
    and written to BENCHMARKS.md; the manual links there instead of copying them."""
    text = page.read_text()
    assert "µs" not in text, f"{page.name} quotes a timing"
    assert not re.search(r"RTF[^|\n]{0,20}\d+(\.\d+)?\s*×", text), page.name
