"""``python -m uav_torchrl.bench train``: the documented JSON keys, from a tiny run."""

import json

from uav_torchrl.bench.__main__ import main


def test_bench_train_writes_the_documented_keys(tmp_path, capsys):
    out = tmp_path / "bench.json"
    small = ["env.world.max_steps=30", "env.world.num_threats=4", "algo.batch_size=16",
             "algo.learning_starts=16", "trainer.checkpoint_every=50"]
    assert main(["train", "--experiments", "robust_ddpg", "ddpg", "--presets", "default", "--episodes", "2",
                 "--warmup-episodes", "0", "--collect-frames", "10", "--json", str(out),
                 *small]) == 0
    assert "s / 1000 frames" in capsys.readouterr().out
    figures = json.loads(out.read_text())["train"]
    assert figures["experiment"] == ["robust_ddpg", "ddpg"]
    rows = figures["s_per_1000_frames"]
    assert [r["experiment"] for r in rows] == ["robust_ddpg", "ddpg"]
    for r in rows:
        assert r["s_per_1000_frames"] > 0 and r["cpu_s_per_1000_frames"] > 0
        assert r["episodes"] == 2 and r["frames"] >= 2
    # delayed learning: every frame of a finished episode is learnt from (past learning_starts)
    assert 0 < rows[0]["updates"] <= rows[0]["frames"]
    for key in ("attack", "no_attack"):
        assert figures["collect_ms_per_frame"][key]["wall"] > 0
        assert figures["collect_ms_per_frame"][key]["cpu"] > 0


def test_bench_train_measures_both_presets_and_the_time_to_quality(tmp_path, capsys):
    import importlib.util

    sb3 = importlib.util.find_spec("stable_baselines3") is not None  # the optional extra sb3
    out = tmp_path / "bench.json"
    small = ["env.world.max_steps=30", "env.world.num_threats=4", "algo.batch_size=16",
             "algo.learning_starts=16", "trainer.checkpoint_every=50", "env.batch_size=4"]
    assert main(["train", "--experiments", "td3", "--presets", "default", "fast", "--episodes", "2",
                 "--fast-episodes", "8", "--warmup-episodes", "0", "--collect-frames", "10",
                 "--time-to-quality", "--ttq-seeds", "0", "1", "--ttq-eval-every", "40",
                 "--ttq-worlds", "4", "--ttq-fast-cap-s", "2", "--ttq-default-cap-s", "2",
                 "--sb3-steps", "120" if sb3 else "0", "--json", str(out), *small]) == 0
    printed = capsys.readouterr().out
    figures = json.loads(out.read_text())["train"]
    assert [(r["experiment"], r["preset"]) for r in figures["s_per_1000_frames"]] == [
        ("td3", "default"), ("td3", "fast")]
    ttq = figures["time_to_quality"]
    agents = {("td3", "fast", 0), ("td3", "fast", 1), ("td3", "default", 0)}
    if sb3:
        agents.add(("sb3_sac", "sb3_defaults", 0))
    assert {(r["agent"], r["preset"], r["seed"]) for r in ttq} == agents
    assert {r["level"] for r in ttq} == {"clean94", "robust88"} and len(ttq) == 2 * len(agents)
    for r in ttq:
        assert set(r) == {"agent", "preset", "seed", "level", "reached", "seconds", "frames"}
        assert r["seconds"] > 0 and r["frames"] > 0
    curves = {(c["agent"], c["seed"], c["preset"]): c["rows"] for c in figures["time_to_quality_curves"]}
    if sb3:
        assert [r["frames"] for r in curves[("sb3_sac", 0, "sb3_defaults")]] == [40, 80, 120]
    for rows in curves.values():
        assert [r["wall_s"] for r in rows] == sorted(r["wall_s"] for r in rows)
    assert (tmp_path / "bench_time_to_quality.png").is_file()
    assert "robust88" in printed
