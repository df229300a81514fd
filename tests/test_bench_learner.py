"""``python -m uav_torchrl.bench learner``: the figures it reports (timings are not checked)."""
import argparse

from uav_torchrl.bench import learner


def test_bench_learner_reports_both_paths_and_equal_results():
    parser = argparse.ArgumentParser()
    learner.add_arguments(parser)
    args = parser.parse_args(["--updates", "2", "--rounds", "1", "--no-compile",
                              "--buffer-size", "512", "--batch-size", "32", "--seeds", "2"])
    table, figures = learner.run(args)
    assert {"ours_ms", "stock_ms", "speedup", "max_abs_param_diff"} <= figures.keys()
    assert figures["ours_ms"] > 0 and figures["stock_ms"] > 0
    assert figures["ours_compiled_ms"] is None and figures["updates_per_variant"] == 22
    # same updates, same indices, the stock's Adam: the very same parameters
    assert figures["max_abs_param_diff_same_adam"] == 0.0
    assert figures["max_abs_param_diff"] < 1e-5
    assert "stock" in table and "ours" in table
    assert figures["seeds"]["S"] == 2 and figures["seeds"]["stacked_ms"] > 0
