"""Ablation table builder (`uav_torchrl.analysis.ablation`)."""

from __future__ import annotations

import json

import yaml

from uav_torchrl.analysis.ablation import episodes_to_reach, main


def test_episodes_to_reach_counts_from_a_full_window():
    outcomes = ["crash"] * 10 + ["hit"] * 10
    # window 4: the rolling rate first reaches 0.75 at episode 13 (3 hits of the last 4)
    assert episodes_to_reach(outcomes, 0.75, 4) == 13
    assert episodes_to_reach(outcomes, 1.0, 4) == 14
    assert episodes_to_reach(["hit"] * 3, 0.5, 4) is None  # never a full window
    assert episodes_to_reach(["crash"] * 20, 0.1, 4) is None


def _write_run(path, outcomes, reflight=None):
    path.mkdir(parents=True)
    rows = ["episode,stage,outcome,ret,length,path_length,flight_time,epsilon,world"]
    rows += [f"{i + 1},learning,{o},0,1,0,0.1,0,0" for i, o in enumerate(outcomes)]
    rows += ["999,exploiting,crash,0,1,0,0.1,0,0"]  # exploiting rows are not learning rows
    (path / "metrics.csv").write_text("\n".join(rows) + "\n")
    if reflight is not None:
        (path / "reflight.json").write_text(json.dumps(reflight))


def test_table_reports_final_rates_per_seed_and_reflight(tmp_path):
    runs = tmp_path / "runs"
    _write_run(runs / "a_s0", ["crash"] * 5 + ["hit"] * 5,
               {"clean": {"hit": 0.9}, "disturbed": {"hit": 0.8}})
    _write_run(runs / "a_s1", ["hit"] * 5 + ["crash"] * 5,
               {"clean": {"hit": 0.5}, "disturbed": {"hit": 0.4}})
    _write_run(runs / "b_s0", ["crash"] * 10)
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"runs_root": str(runs), "rows": [
        {"name": "a", "factor": "baseline", "setting": "A", "seeds": [0, 1]},
        {"name": "b", "factor": "gamma", "setting": "B", "seeds": [0, 1]}]}))
    md = main([str(study), "--out", str(tmp_path / "out"), "--window", "4"])
    line_a, line_b = md.splitlines()[2:4]
    # a: last 4 learning episodes: seed 0 all hits, seed 1 all crashes -> mean 50
    assert "| 50.0 (100, 0) |" in line_a
    # exploiting stage: one crash per run; then the re-flown rates
    assert "| 0.0 (0, 0) | 70.0 (90, 50) | 60.0 (80, 40) |" in line_a
    assert "| 0.0 (0) | 10 | 1 |" in line_b  # only seed 0 exists
    assert (tmp_path / "out" / "curves_gamma.png").stat().st_size > 0


def test_row_dir_pattern_reads_runs_kept_elsewhere(tmp_path):
    """A row's ``dir`` (with ``{name}`` and ``{seed}``) replaces ``<runs_root>/<name>_s<seed>``;
    the exploiting column is the hit rate over the runs' exploiting episodes."""
    _write_run(tmp_path / "elsewhere" / "seed3", ["hit"] * 4)
    with (tmp_path / "elsewhere" / "seed3" / "metrics.csv").open("a") as fh:
        fh.write("1000,exploiting,hit,0,1,0,0.1,0,0\n" * 3)  # 3 hits of 4 exploiting episodes
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({"runs_root": str(tmp_path / "runs"), "rows": [
        {"name": "p", "factor": "baseline", "setting": "P", "seeds": [3],
         "dir": str(tmp_path / "elsewhere" / "seed{seed}")}]}))
    line = main([str(study), "--out", str(tmp_path / "out"), "--window", "4"]).splitlines()[2]
    assert "| 100.0 (100) | 4 | 1 | 75.0 (75) |" in line
