"""``python -m uav_torchrl.bench soak``: its memory windows, leak and NaN flags, at tiny sizes."""

import json
import math

import numpy as np
import pytest
import torch

from uav_torchrl.bench.__main__ import main
from uav_torchrl.bench.soak import MIB, memory_summary, soak_env
from uav_torchrl.envs import UAVWorldConfig

TINY_WORLD = UAVWorldConfig(num_threats=4, max_steps=20, check_actions=False)


def test_memory_summary_compares_the_first_and_last_windows_after_the_warmup():
    x = np.arange(101.0)
    rss = np.full(101, 100 * MIB)
    rss[:12] = 10 * MIB  # start-up: the warm-up (10 %) and 2 of the first window's 21 samples
    rss[60:] += 3 * MIB  # a step of 3 MiB in the second half
    rss[100] = 500 * MIB  # at x == end: after the loop, left out of the windows
    s = memory_summary(x, rss, start=0, end=100, warmup=0.1, window=0.2, tolerance_mib=2.0)
    assert s["first_mib"] == pytest.approx(100.0)
    assert s["last_mib"] == pytest.approx(103.0)
    assert s["growth_mib"] == pytest.approx(3.0)
    assert s["peak_mib"] == pytest.approx(500.0)
    assert s["leak"] is True
    assert memory_summary(x, rss, start=0, end=100, warmup=0.1, window=0.2,
                          tolerance_mib=4.0)["leak"] is False
    # episodes are whole numbers: a window is at least one episode wide
    s = memory_summary(x[:4], rss[:4] * 0 + MIB, start=2, end=3, warmup=0.1, window=0.1,
                       tolerance_mib=1.0, resolution=1)
    assert s["window_samples"] == [1, 1]
    with pytest.raises(ValueError, match="too few RSS samples"):
        memory_summary(x[:4], rss[:4], start=2, end=3, warmup=0.1, window=0.1, tolerance_mib=1.0)
    with pytest.raises(ValueError, match="window=0.6"):
        memory_summary(x, rss, start=0, end=100, warmup=0.0, window=0.6, tolerance_mib=1.0)


def _soak(on_step=None):
    return soak_env(16 * 200, 16, TINY_WORLD, sample_every=5, tolerance_mib=8.0,
                    on_step=on_step, progress=False)


def test_env_soak_passes_a_clean_run_and_flags_an_injected_leak():
    clean = _soak()
    assert clean["ok"] and not clean["leak"] and clean["nonfinite"] == 0
    assert clean["world_steps"] == 3200 and clean["samples"] == 41
    assert clean["episodes"] >= 16  # auto-reset: every world was lost by step 20 at the latest
    kept = []
    leaky = _soak(on_step=lambda k, td: kept.append(torch.ones(1 << 16)))  # 256 KiB a step
    assert leaky["leak"] and not leaky["ok"]
    # ~140 steps between the windows' medians, 0.25 MiB each: 35 MiB. Less shows when earlier
    # tests in the process left freed heap for the allocator to reuse (23 MiB measured after
    # test_evaluate), never more.
    assert 0.5 * 35.0 <= leaky["growth_mib"] <= 1.3 * 35.0


def test_env_soak_counts_non_finite_observations_and_rewards():
    def poison(k, td):
        if k == 7:
            td["next", "observation"][3, 0] = math.nan
            td["next", "reward"][5] = math.inf

    s = _soak(on_step=poison)
    assert s["nonfinite"] == 2 and not s["ok"]


def test_bench_soak_cli_writes_json_and_figure_with_the_buffer_full_episode(tmp_path, capsys):
    out = tmp_path / "soak.json"
    tiny = ["env.world.max_steps=30", "env.world.num_threats=4", "algo.batch_size=16",
            "algo.learning_starts=16", "algo.buffer_size=40", "trainer.checkpoint_every=50"]
    assert main(["soak", "--world-steps", "640", "--batch-size", "16", "--sample-every", "2",
                 "--episodes", "4", "--sample-seconds", "0.05", "--no-progress",
                 "--json", str(out), *tiny]) == 0
    assert "growth MiB" in capsys.readouterr().out
    figures = json.loads(out.read_text())["soak"]
    assert (tmp_path / "soak.png").stat().st_size > 0
    env, train = figures["env"], figures["train"]
    assert env["world_steps"] == 640 and env["nonfinite"] == 0
    assert train["episodes"] == 4 and train["nonfinite"] == 0 and train["completed"]
    # the buffer (40 transitions) is full from the first episode whose frames reach 40
    lengths = np.cumsum(train["lengths"])
    assert train["buffer_full_episode"] == int(np.argmax(lengths >= 40)) + 1
    assert len(train["x"]) == len(train["rss_mib"]) == train["samples"] >= 2
