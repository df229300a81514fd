"""The product's text describes the software and its results, not the history of its making.

README, CONTRIBUTING, docs/, the committed reports and study files under outputs/reference/,
the config files, the code and the tests (their names, comments and docstrings) carry no
work-round words: no numbered or named rounds of work, no references to tracker tickets, no
"Earlier, <date>" narrative. Dates stay where they stamp a measurement.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

_ORDINALS = ("first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|"
             "twelfth|thirteenth|fourteenth|fifteenth|sixteenth|seventeenth|eighteenth|"
             "nineteenth|twentieth")
#: (what it is, pattern), matched case-insensitively line by line.
HISTORY = [
    ("a work period", r"\bsess" r"ions?\b"),
    ("a numbered round of work", rf"\b(?:{_ORDINALS})[ -]round\b"),
    ("a tracker ticket", r"\biss" r"ues?\s*#?\d+"),
    ("the tracker ticket", r"\bthe iss" r"ue(?:'s)?\b"),
    ("dated narrative", r"\b(?:earlier|latest|before)\s*,\s*20\d\d-\d\d-\d\d"),
]
_PATTERNS = [(what, re.compile(p, re.IGNORECASE)) for what, p in HISTORY]


def product_files() -> list[Path]:
    """Every file the rule covers."""
    files = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", ROOT / "pyproject.toml"]
    files += sorted((ROOT / "docs").rglob("*.md"))
    files += sorted((ROOT / "outputs" / "reference").rglob("*.md"))
    files += sorted((ROOT / "outputs" / "reference").rglob("*.yaml"))
    files += sorted((ROOT / "conf").rglob("*.yaml"))
    files += sorted((ROOT / "uav_torchrl").rglob("*.py"))
    files += sorted((ROOT / "tests").rglob("*.py"))
    files.append(ROOT / ".ci" / "run")
    return [f for f in files if f.is_file()]


def history_words(text: str) -> list[tuple[int, str, str]]:
    """``(line number, what, the matched words)`` of every history word in ``text``."""
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        for what, pattern in _PATTERNS:
            match = pattern.search(line)
            if match:
                found.append((number, what, match.group(0)))
    return found


def test_the_product_files_carry_no_history_words():
    hits = [f"{path.relative_to(ROOT)}:{number}: {what} ({words!r})"
            for path in product_files()
            for number, what, words in history_words(path.read_text(encoding="utf-8"))]
    assert not hits, "history words in the product (they belong in commit messages):\n" + "\n".join(hits)


def test_the_rule_covers_the_documents_the_code_and_the_tests():
    names = {str(p.relative_to(ROOT)) for p in product_files()}
    for name in ("README.md", "docs/training.md", "outputs/reference/LEARNING.md",
                 "outputs/reference/REPORT.md", "uav_torchrl/pipeline/run.py",
                 "tests/test_product_text.py", "conf/settings/fast.yaml"):
        assert name in names, name


@pytest.mark.parametrize("planted, what", [
    ("Measured in the ninth sess" "ion on two cores.", "a work period"),
    ("| learner | 3 | the thi" "rd round of runs |", "a numbered round of work"),
    ("def test_results_match_iss" "ue_7():  # iss" "ue 7", "a tracker ticket"),
    ("As the iss" "ue's goal asks.", "the tracker ticket"),
    ("Earl" "ier, 2026-12-13 21:07 UTC, same machine", "dated narrative"),
])
def test_a_planted_history_word_is_found(planted, what):
    text = "A clean line about the software.\n" + planted + "\n"
    found = history_words(text)
    assert [(number, kind) for number, kind, _ in found][:1] == [(2, what)]


@pytest.mark.parametrize("clean", [
    "The first pass maps the tests to the functions.",
    "Measured 2026-12-21 on a 2-core AMD EPYC VM (commit 08b612d).",
    "Every issue of a checkpoint is refused with a message naming it.",
    "ε rounds off at eps_min.",
])
def test_ordinary_words_are_not_history(clean):
    assert history_words(clean) == []
