"""The README's doctest examples run as written."""

from __future__ import annotations

import doctest
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_doctests() -> None:
    result = doctest.testfile(str(ROOT / "README.md"), module_relative=False, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0


def test_readme_summary_is_the_generated_one() -> None:
    # The README quotes results/benchmark.md's summary table (written by make benchmark) as it is.
    generated = (ROOT / "results" / "benchmark.md").read_text().splitlines()
    start = next(i for i, line in enumerate(generated) if line.startswith("| controller | TipIn-v0"))
    table = generated[start : next(i for i in range(start, len(generated)) if not generated[i].startswith("|"))]
    assert len(table) > 3
    assert "\n".join(table) in (ROOT / "README.md").read_text()


def test_readme_headline_is_the_generated_one() -> None:
    # The README's headline paragraph about the results is results/benchmark.md's, word for word.
    line = next(
        x for x in (ROOT / "results" / "benchmark.md").read_text().splitlines() if x.startswith("**Headline.**")
    )
    assert " ".join(line.split()) in " ".join((ROOT / "README.md").read_text().split())
