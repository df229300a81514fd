"""Saturation report (`uav_torchrl.analysis.diagnostics`) from a real run's checkpoint."""
from __future__ import annotations

import pytest

from uav_torchrl.analysis.diagnostics import saturation_report
from uav_torchrl.pipeline import train
from uav_torchrl.pipeline.safe_files import load_file, save_file

FAST = {"env": {"world": {"num_threats": 4, "max_steps": 40}},
        "trainer": {"learning_episodes": 3, "exploiting_episodes": 0, "progress": False},
        "algo": {"batch_size": 16, "learning_starts": 16}}


def test_report_sees_an_actor_pinned_at_the_stop_bound(tmp_path):
    run = train({**FAST, "output_dir": str(tmp_path / "run")}).run_dir
    fresh = saturation_report(run, samples=256)
    assert fresh["saturated_share"][0] < 0.5
    # pin the speed channel: a huge bias on the actor's last layer, output 0 (a_v)
    path = run / "checkpoints" / "last.pt"
    state = load_file(path, kind="checkpoint")
    biases = [k for k, v in state["loss"].items()
              if k.startswith("actor_network_params") and k.endswith("bias") and v.shape == (2,)]
    assert len(biases) == 1
    state["loss"][biases[0]][0] = 8.0
    save_file(path, state, kind="checkpoint")
    pinned = saturation_report(run, samples=256)
    assert pinned["saturated_share"][0] == pytest.approx(1.0)
    assert pinned["action_quantiles_5_25_50_75_95"][0][0] == pytest.approx(1.0, abs=1e-4)
    assert len(pinned["dq_da_mean"]) == 2 and 0.0 <= pinned["dq_da_positive_share"][1] <= 1.0
