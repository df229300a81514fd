"""Gathering protocol runs: layout, refusal of unfinished runs, the per-seed table."""

from __future__ import annotations

import csv
import json

import pytest
import yaml

from uav_torchrl.analysis.protocol import collect, load, main, table
from uav_torchrl.pipeline.episodes import CSV_FIELDS


def _run(root, name, seed, outcomes, *, completed=True, exploit_hit=0.5, world=None):
    d = root / f"{name}_{seed}"
    d.mkdir(parents=True)
    cfg = {"experiment_name": name, "seed": seed}
    if world is not None:
        cfg["env"] = {"world": world}
    (d / "config.yaml").write_text(yaml.safe_dump(cfg))
    n = len(outcomes)
    rates = {o: outcomes[-500:].count(o) / len(outcomes[-500:]) for o in ("hit", "crash", "lost")}
    (d / "summary.json").write_text(json.dumps({
        "episodes": n + 4, "completed": completed, "interrupted": None if completed else "SIGTERM",
        "learning": rates,
        "exploiting": {"hit": exploit_hit, "crash": 1 - exploit_hit, "lost": 0.0}}))
    with (d / "metrics.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_FIELDS)
        for i, o in enumerate(outcomes, 1):
            w.writerow([i, "learning", o, 1.0, 10, 5.0, 1.0, 0.0, 0])
        for i in range(4):
            w.writerow([n + i + 1, "exploiting", "crash", 0.0, 10, 5.0, 1.0, 0.0, 0])
    (d / "reflight.json").write_text(json.dumps({"clean": {"hit": 0.9}, "disturbed": {"hit": 0.8}}))
    (d / "policy.pt").write_bytes(f"{name}{seed}".encode())
    return d


def test_collect_lays_runs_out_by_experiment_and_seed(tmp_path):
    runs = [_run(tmp_path / "r", "ddpg", s, ["hit"] * 10) for s in (0, 2)]
    (runs[0] / "critic.pt").write_bytes(b"critic0")
    collect(runs, tmp_path / "ref")
    policies = tmp_path / "ref/policies/ddpg"
    for s in (0, 2):
        assert (policies / f"seed{s}.pt").read_bytes() == f"ddpg{s}".encode()
        got = sorted(p.name for p in (tmp_path / "ref/runs/ddpg" / f"seed{s}").iterdir())
        want = ["config.yaml", "metrics.csv", "reflight.json", "summary.json"] + ["critic.pt"] * (s == 0)
        assert got == sorted(want)
    assert (policies / "seed0.critic.pt").read_bytes() == b"critic0"
    assert (tmp_path / "ref/runs/ddpg/seed0/critic.pt").read_bytes() == b"critic0"
    assert sorted(p.name for p in policies.iterdir()) == ["seed0.critic.pt", "seed0.pt", "seed2.pt"]
    # a run collected again without a critic leaves no stale one beside its new policy
    (runs[0] / "critic.pt").unlink()
    collect(runs[:1], tmp_path / "ref")
    assert not (policies / "seed0.critic.pt").exists()
    assert not (tmp_path / "ref/runs/ddpg/seed0/critic.pt").exists()


def test_collect_refuses_an_unfinished_run_unless_partial(tmp_path):
    run = _run(tmp_path / "r", "dqn", 1, ["hit"], completed=False)
    with pytest.raises(ValueError, match=r"dqn_1.*SIGTERM.*--partial"):
        collect([run], tmp_path / "ref")
    assert not (tmp_path / "ref").exists()
    collect([run], tmp_path / "ref", partial=True)
    assert (tmp_path / "ref/policies/dqn/seed1.pt").exists()


def test_table_gives_each_seed_and_the_mean_over_seeds(tmp_path):
    # seed 0: 100 crashes then 100 hits -> last-500 hit 50 %, 70 % rolling hit at episode 170;
    # seed 1: all hits -> 100 %, reached at episode 100. Mean 75.0 ± 35.4 (sd, ddof 1).
    runs = [_run(tmp_path / "r", "robust_ddpg", 0, ["crash"] * 100 + ["hit"] * 100, exploit_hit=0.6),
            _run(tmp_path / "r", "robust_ddpg", 1, ["hit"] * 200, exploit_hit=0.8)]
    collect(runs, tmp_path / "ref")
    text = table(load(tmp_path / "ref"))
    rows = [line for line in text.splitlines() if line.startswith("| robust_ddpg |")]
    assert rows[0].split("|")[3:8] == [" 204 ", " 50.0 / 50.0 / 0.0 ", " 60.0 / 40.0 / 0.0 ",
                                       " 90.0 / 80.0 ", " 170 "]
    assert rows[1].split("|")[7] == " 100 "
    assert rows[2].split("|")[2:7] == [" 2 ", " 75.0 ± 35.4 ", " 92.6 ", " 70.0 ± 14.1 ", " 91.0 "]


def test_report_writes_the_table_and_one_figure_per_experiment(tmp_path):
    collect([_run(tmp_path / "r", "sac", 0, ["hit"] * 30)], tmp_path / "ref")
    main(["report", "--dest", str(tmp_path / "ref")])
    out = tmp_path / "ref/learning"
    assert "| sac | 0 | 34 |" in (out / "protocol.md").read_text()
    assert (out / "protocol_sac.png").stat().st_size > 1000 and (out / "protocol_all.png").exists()


def test_report_says_which_runs_learnt_in_a_disturbed_world(tmp_path):
    """The report's header names the learning world: clean for the paper's protocol, the
    sigmas per experiment where a run learnt disturbed (read from each run's config)."""
    collect([_run(tmp_path / "r", "ddpg", 0, ["hit"] * 30)], tmp_path / "clean")
    main(["report", "--dest", str(tmp_path / "clean")])
    head = (tmp_path / "clean/learning/protocol.md").read_text().split("\n\n")[1]
    assert "Learning world clean" in head and "σ = 10 / 10 / 5°." in head
    noisy = {"sigma_xdot": 15.0, "sigma_ydot": 15.0, "sigma_psidot_deg": 7.5}
    collect([_run(tmp_path / "r", "robust_ddpg", 0, ["hit"] * 30, world=noisy),
             _run(tmp_path / "r", "td3", 0, ["hit"] * 30)], tmp_path / "noisy")
    main(["report", "--dest", str(tmp_path / "noisy")])
    head = (tmp_path / "noisy/learning/protocol.md").read_text().split("\n\n")[1]
    assert "Learning world disturbed" in head
    assert "robust_ddpg: σ = 15 / 15 / 7.5°" in head and "td3: clean" in head


def _with_validation(run, wall_s, best, last):
    summary = json.loads((run / "summary.json").read_text())
    row = {"frames": 1000, "wall_s": 30.0}
    summary.update(wall_clock_s=wall_s, validation={
        "worlds": 200, "seed": 200000,
        "best": {**row, "clean_hit": best[0], "disturbed_hit": best[1]},
        "last": {**row, "frames": 2000, "clean_hit": last[0], "disturbed_hit": last[1]}})
    (run / "summary.json").write_text(json.dumps(summary))
    for name in ("eval.csv", "eval_curve.png", "best.pt"):
        (run / name).write_bytes(name.encode())
    return run


def test_runs_that_evaluated_bring_their_evaluations_and_best_policy(tmp_path):
    run = _with_validation(_run(tmp_path / "r", "td3", 1, ["hit"] * 10), 120.0, (0.95, 0.9),
                           (0.93, 0.85))
    collect([run], tmp_path / "ref")
    assert (tmp_path / "ref/policies/td3/seed1.best.pt").read_bytes() == b"best.pt"
    for name in ("eval.csv", "eval_curve.png"):
        assert (tmp_path / "ref/runs/td3/seed1" / name).read_bytes() == name.encode()
    main(["report", "--dest", str(tmp_path / "ref")])
    text = (tmp_path / "ref/learning/protocol.md").read_text()
    assert "| td3 | 1 | 2.0 | 2000 | 95.0 / 90.0 | 30 | 93.0 / 85.0 |" in text
    # a run without a best policy, collected again, leaves none behind
    (run / "best.pt").unlink()
    collect([run], tmp_path / "ref")
    assert not (tmp_path / "ref/policies/td3/seed1.best.pt").exists()


def test_a_report_without_evaluations_has_no_validation_section(tmp_path):
    collect([_run(tmp_path / "r", "ddpg", 0, ["hit"] * 10)], tmp_path / "ref")
    main(["report", "--dest", str(tmp_path / "ref")])
    assert "Evaluation during training" not in (tmp_path / "ref/learning/protocol.md").read_text()


def test_compare_gives_both_collections_and_welchs_test(tmp_path):
    for dest, hits in (("a", (0.90, 0.92, 0.94)), ("b", (0.80, 0.82, 0.84))):
        runs = []
        for seed, h in enumerate(hits):
            run = _run(tmp_path / f"r{dest}", "td3", seed, ["hit"] * 10)
            (run / "reflight.json").write_text(json.dumps({"clean": {"hit": h},
                                                           "disturbed": {"hit": h - 0.1}}))
            runs.append(run)
        collect(runs, tmp_path / dest)
    main(["report", "--dest", str(tmp_path / "a"), "--compare", str(tmp_path / "b")])
    text = (tmp_path / "a/learning/protocol.md").read_text()
    from scipy.stats import ttest_ind

    p = ttest_ind([0.90, 0.92, 0.94], [0.80, 0.82, 0.84], equal_var=False).pvalue
    assert f"| td3 | clean | 92.0 ± 2.0 (3) | 82.0 ± 2.0 (3) | +10.0 | {p:.2f} |" in text
    assert "| td3 | disturbed | 82.0 ± 2.0 (3) | 72.0 ± 2.0 (3) | +10.0 |" in text


def test_gather_reflies_collects_and_reports_a_sweep(tmp_path, monkeypatch):
    flown = []

    def fake_reflight(policy, *, num_worlds, seed):
        flown.append((policy.parent.name, num_worlds, seed))
        return {"clean": {"hit": 0.9}, "disturbed": {"hit": 0.7}}

    monkeypatch.setattr("uav_torchrl.analysis.reflight.reflight", fake_reflight)
    sweep = tmp_path / "multirun"
    done = _run(sweep / "0", "td3", 0, ["hit"] * 10)
    fresh = _run(sweep / "1", "td3", 1, ["hit"] * 10)
    for run in (done, fresh):
        (run / "run.json").write_text("{}")
    (fresh / "reflight.json").unlink()
    (sweep / "2" / "not_a_run").mkdir(parents=True)  # a directory without a run is skipped
    main(["gather", str(sweep), "--dest", str(tmp_path / "ref")])
    assert flown == [("td3_1", 500, 10_000)]  # only the run without a re-flight
    assert json.loads((tmp_path / "ref/runs/td3/seed1/reflight.json").read_text())["disturbed"] == {"hit": 0.7}
    assert (tmp_path / "ref/learning/protocol.md").exists()
    with pytest.raises(FileNotFoundError, match="no finished runs"):
        main(["gather", str(sweep / "2"), "--dest", str(tmp_path / "ref")])
