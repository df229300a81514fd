"""The report's ceiling section: per condition the planner, the best learner and the robust
recipe's agent, with their gaps in points."""

from __future__ import annotations

import pytest

from uav_torchrl.evaluate.ceiling import ceiling_markdown, ceiling_rows


def _seeds(*hits):
    return {s: {"hit": h} for s, h in enumerate(hits)}


FLIGHTS = {
    "fresh:clean": {"planner": _seeds(0.99), "robust": _seeds(0.98, 0.96), "td3": _seeds(0.985),
                    "heuristic": _seeds(0.93)},
    "fresh:exploiting": {"planner": _seeds(0.98), "robust": _seeds(0.94, 0.95), "td3": _seeds(0.90),
                         "heuristic": _seeds(0.76)},
    "sweep:density=0.5": {"planner": _seeds(0.95), "td3": _seeds(0.40)},
    "table2:fixed": {"planner": _seeds(1.0), "robust": _seeds(1.0)},  # not a ceiling condition
}


def test_each_condition_names_the_best_learner_and_the_robust_agent_with_their_gaps():
    rows = {r["condition"]: r for r in ceiling_rows(FLIGHTS)}
    assert list(rows) == ["disturbed", "clean", "density=0.5"]
    clean, disturbed, dense = rows["clean"], rows["disturbed"], rows["density=0.5"]
    assert clean["best_learner"] == "td3" and disturbed["best_learner"] == "robust"
    assert clean["robust"] == pytest.approx(0.97)  # the mean over its seeds
    assert clean["robust_gap_points"] == pytest.approx(2.0)
    assert disturbed["robust_gap_points"] == pytest.approx(3.5)
    assert dense["robust"] is None and dense["robust_gap_points"] is None
    assert dense["gap_points"] == pytest.approx(55.0)


def test_the_section_counts_the_conditions_where_robust_is_within_two_points():
    text = "\n".join(ceiling_markdown(ceiling_rows(FLIGHTS), {"samples": 8, "horizon": 5}))
    assert "| clean | 99.0 | td3 | 98.5 | +0.5 | 97.0 | +2.0 | 93.0 |" in text
    assert "| density=0.5 | 95.0 | td3 | 40.0 | +55.0 |  |  |  |" in text
    assert "`robust` is within 2 points of the planner (or above it) in 1 of 2 conditions" in text
    assert "its largest gap is +3.5 points" in text
