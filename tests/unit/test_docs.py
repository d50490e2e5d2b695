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


NUMBER_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7,
                "eight": 8, "nine": 9, "ten": 10, "eleven": 11, "twelve": 12,
                "sixteen": 16}
FMU_COUNT = re.compile(r"\b(\d+|" + "|".join(NUMBER_WORDS) + r")\s+(MARES\s+|Jason\s+)?"
                       r"(?:FMUs|kinds)\b", re.I)


@pytest.mark.parametrize("page", PAGES + [ROOT / "orchestrator" / "commands.py",
                                          ROOT / "orchestrator" / "preflight.py"],
                         ids=lambda p: p.name)
def test_fmu_counts_are_the_codes(page):
    """Issue 27 ("the six MARES FMUs", "all 12 FMUs" where there are 8 and 16): a count of
    FMUs or kinds is the build's: len(KINDS) per preset, len(KINDS) x presets in all."""
    from orchestrator.build import KINDS
    from uvms.presets import PRESETS
    per, total = len(KINDS), len(KINDS) * len(PRESETS)
    for m in FMU_COUNT.finditer(page.read_text()):
        word = m.group(1).lower()
        n = NUMBER_WORDS.get(word) or int(word)
        allowed = {per} if m.group(2) or "kinds" in m.group(0).lower() else {per, total}
        assert n in allowed, (f"{page.name}: {m.group(0)!r}: the build makes {per} FMUs "
                              f"per preset, {total} in all")


def _exit_codes() -> set[int]:
    """The exit codes the CLI returns: cli.main's and the commands' ``return N`` and
    ``cmd_run``'s status map."""
    codes = set()
    for f in ("cli.py", "commands.py", "batch/commands.py"):
        text = (ROOT / "orchestrator" / f).read_text()
        codes |= {int(c) for c in re.findall(r"\breturn (\d+)\b", text)}
        codes |= {int(c) for c in re.findall(r'"(?:completed|failed|interrupted)": (\d+)',
                                              text)}
    return codes


def test_the_exit_codes_stated_are_the_codes():
    """The README's "Exit codes everywhere" and docs/batch.md's exit codes name every code
    the CLI returns (issue 27: batch.md omitted 130), and no other."""
    codes = _exit_codes()
    assert codes == {0, 1, 2, 130}, codes
    readme = (ROOT / "README.md").read_text()
    line = next(x for x in readme.split("\n\n") if x.startswith("Exit codes everywhere"))
    batch = (ROOT / "docs" / "batch.md").read_text()
    section = batch.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    parts = re.split(r"`(grid|campaign)`:", section)[1:]
    stated = [("README.md", line)] + [(f"docs/batch.md ({parts[k]})", parts[k + 1])
                                      for k in range(0, len(parts), 2)]
    assert len(stated) == 3, "docs/batch.md states the exit codes of grid and campaign"
    for where, text in stated:
        stated = {int(c) for c in re.findall(r"\b(\d+) [a-z]", text)}
        assert stated == codes, f"{where} states exit codes {sorted(stated)}, the CLI " \
                                f"returns {sorted(codes)}"
