"""Results are told once: in the reports the experiments and benchmarks write under docs/results.

The convention for the other pages (README.md and docs/, the reports themselves aside): a result
figure quoted in prose is a link to the report it comes from, ``[7.40](results/paper/results.md)``
or ``[35.5](results/bench-loop.json)x``, and each number of the link's text appears, as that
number, in that report. A figure whose report changes no longer checks, and the page must follow.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
REPORTS = (".md", ".json", ".jsonl")  # the reports a figure may be quoted from

LINK = re.compile(r"\[([^\]]*)\]\(([^)\s#]+)(?:#[^)]*)?\)")
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def pages() -> list[Path]:
    """The pages that quote results: the README and every page of docs/ but the reports."""
    docs = [p for p in sorted((ROOT / "docs").rglob("*.md")) if RESULTS not in p.parents]
    return [ROOT / "README.md", *docs]


def occurs(number: str, text: str) -> bool:
    """Whether ``number`` is in ``text`` as a number of its own, not part of a longer one."""
    return re.search(rf"(?<![\d.]){re.escape(number)}(?!\.?\d)", text) is not None


def unfound_figures(page: Path, results: Path = RESULTS) -> list[str]:
    """The figures ``page`` quotes from a report under ``results`` that are not in it."""
    problems = []
    for text, target in LINK.findall(page.read_text(encoding="utf-8")):
        report = (page.parent / target).resolve()
        quoted = NUMBER.findall(text)
        if not quoted or results not in report.parents or report.suffix not in REPORTS:
            continue
        if not report.is_file():
            problems.append(f"{page.name}: [{text}] links to {target}, which does not exist")
            continue
        body = report.read_text(encoding="utf-8")
        problems += [
            f"{page.name}: {number} (in [{text}]) is not in {target}"
            for number in quoted
            if not occurs(number, body)
        ]
    return problems


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_quoted_figure_is_in_its_report(page: Path) -> None:
    assert not unfound_figures(page)


def test_the_pages_quote_figures_this_way() -> None:
    # The convention is in use: the README and the experiments' pages quote their figures so.
    quoting = {p.name for p in pages() if any(LINK.findall(p.read_text(encoding="utf-8")))}
    assert {"README.md", "reproduction.md", "speed.md"} <= quoting


def test_the_check_finds_a_wrong_figure(tmp_path: Path) -> None:
    results = tmp_path / "docs" / "results"
    (results / "demo").mkdir(parents=True)
    table = "| setting | speed-up |\n|---|---|\n| c0 = 30 | 7.40 |\n"
    (results / "demo" / "results.md").write_text(table)
    page = tmp_path / "docs" / "page.md"

    def check() -> list[str]:
        return unfound_figures(page, results)

    page.write_text("It learns [7.40](results/demo/results.md) times sooner.\n")
    assert check() == []

    page.write_text("It learns [7.5](results/demo/results.md) times sooner.\n")
    assert check() == ["page.md: 7.5 (in [7.5]) is not in results/demo/results.md"]

    page.write_text("It learns [7.4](results/demo/results.md) or [40](results/demo/results.md).\n")
    assert len(check()) == 2, "7.4 is not 7.40, nor is 40 a part of it"

    page.write_text("[7.40](results/demo/missing.md), [the table](results/demo/missing.md)\n")
    assert len(check()) == 1 and "does not exist" in check()[0], "a link with no figure is not one"
