"""``python -m uav_torchrl.analysis.planner_compute``: settings parsed and refused by name, one
row per (setting, condition, knowledge) on validation worlds, files written and a rerun resumed."""

from __future__ import annotations

import json

import pytest

from uav_torchrl.analysis import planner_compute
from uav_torchrl.analysis.planner_compute import main, parse_setting


def test_settings_are_parsed_with_the_types_of_the_planner_config():
    assert parse_setting("samples=64,horizon=20,cost_to_go=euclidean,noise_std=0.1/0.3") == {
        "samples": 64, "horizon": 20, "cost_to_go": "euclidean", "noise_std": (0.1, 0.3)}
    assert parse_setting("compile=false") == {"compile": False}


@pytest.mark.parametrize("text, named", [("horizn=3", "horizn=3"), ("samples", "samples"),
                                         ("horizon=0", "planner.horizon=0")])
def test_bad_settings_are_refused_by_name(text, named):
    with pytest.raises((SystemExit, ValueError), match=named):
        parse_setting(text)


def test_rows_files_and_resume(tmp_path, monkeypatch):
    out = tmp_path / "planner"
    args = ["--worlds", "2", "--conditions", "clean", "--out", str(out), "--threads", "1",
            "--settings", "samples=4,horizon=3,compile=false", "samples=8,horizon=3,compile=false"]
    rows = main(args)
    assert [(r["samples"], r["horizon"], r["condition"]) for r in rows] == [(4, 3, "clean"),
                                                                          (8, 3, "clean")]
    for r in rows:
        assert r["worlds"] == 2 and 0 <= r["hit"] <= 1 and r["ms_per_decision"] > 0
        assert r["hit"] + r["crash"] + r["lost"] == pytest.approx(1.0)
    assert "| clean | world | 4 | 3 | grid |" in (out / "compute.md").read_text()
    assert (out / "compute.png").stat().st_size > 1000
    assert len(json.loads((out / "compute.json").read_text())["rows"]) == 2

    def fail(*a, **k):
        raise AssertionError("a finished row was flown again")

    monkeypatch.setattr(planner_compute, "measure", fail)
    assert len(main(args)) == 2


def test_what_the_planner_knows_is_a_row_of_its_own(tmp_path, monkeypatch):
    """``--knowledge sensor`` flies the sensed planner beside the rows that know the world."""
    out = tmp_path / "planner"
    base = ["--worlds", "2", "--conditions", "clean", "--out", str(out), "--threads", "1",
            "--settings", "samples=4,horizon=3,compile=false"]
    main(base)
    assert not (out / "knowledge.png").exists()  # one knowledge: no comparison to draw
    flown = []
    real = planner_compute.make_planner
    monkeypatch.setattr(planner_compute, "make_planner",
                        lambda *a, **k: flown.append(a[2]) or real(*a, **k))
    rows = main(base + ["--knowledge", "sensor"])
    assert flown == ["sensor"]
    assert [r["knowledge"] for r in rows] == ["world", "sensor"]
    assert "| clean | sensor | 4 | 3 | grid |" in (out / "compute.md").read_text()
    assert (out / "knowledge.png").stat().st_size > 1000
    with pytest.raises(SystemExit):
        main(base + ["--knowledge", "everything"])
