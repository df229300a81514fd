"""``python -m uav_torchrl.bench train``: the documented JSON keys, from a tiny run."""

import json

from uav_torchrl.bench.__main__ import main


def test_bench_train_writes_the_documented_keys(tmp_path, capsys):
    out = tmp_path / "bench.json"
    small = ["env.world.max_steps=30", "env.world.num_threats=4", "algo.batch_size=16",
             "algo.learning_starts=16", "trainer.checkpoint_every=50"]
    assert main(["train", "--experiments", "robust_ddpg", "ddpg", "--episodes", "2",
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
