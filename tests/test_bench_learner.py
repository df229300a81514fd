"""``python -m uav_torchrl.bench learner``: the figures it reports (timings are not checked)."""
import argparse

from uav_torchrl.bench import learner


def test_bench_learner_reports_both_paths_and_equal_results():
    parser = argparse.ArgumentParser()
    learner.add_arguments(parser)
    args = parser.parse_args(["--updates", "2", "--rounds", "1", "--no-compile",
                              "--buffer-size", "512", "--batch-size", "32"])
    table, figures = learner.run(args)
    assert {"ours_ms", "stock_ms", "speedup", "max_abs_param_diff"} <= figures.keys()
    assert figures["ours_ms"] > 0 and figures["stock_ms"] > 0
    assert figures["ours_compiled_ms"] is None and figures["updates_per_variant"] == 22
    # same updates, same indices, the stock's Adam: the very same parameters
    assert figures["max_abs_param_diff_same_adam"] == 0.0
    assert figures["max_abs_param_diff"] < 1e-5
    assert "stock" in table and "ours" in table
    floor = figures["floor"]
    assert floor["gemms"] == 28 and floor["floor_ms"] > 0 and "floor" in table
    assert floor["ours_over_floor"] == figures["ours_ms"] / floor["floor_ms"]


def test_floor_counts_every_product_of_a_ddpg_update_by_hand():
    """Paper networks (actor 38-100-100-2, critic 40-100-100-1), batch 256, counted by hand:
    5 forward passes (3 critic, 2 actor), the critic loss's weight gradients (3) and input
    gradients above the first layer (2), the actor loss's critic input gradients down to the
    action (3), the actor's weight gradients (3) and input gradients above its first layer (2)."""
    import torch

    actor = [torch.nn.Linear(38, 100), torch.nn.Linear(100, 100), torch.nn.Linear(100, 2)]
    critic = [torch.nn.Linear(40, 100), torch.nn.Linear(100, 100), torch.nn.Linear(100, 1)]
    shapes = learner.floor_gemms(actor, critic, 256)
    c_fwd = [(256, 40, 100), (256, 100, 100), (256, 100, 1)]
    a_fwd = [(256, 38, 100), (256, 100, 100), (256, 100, 2)]
    expected = (c_fwd * 3 + a_fwd * 2
                + [(40, 256, 100), (100, 256, 100), (100, 256, 1)]      # critic weight grads
                + [(256, 100, 100), (256, 1, 100)]                      # critic loss input grads
                + [(256, 100, 40), (256, 100, 100), (256, 1, 100)]      # down to the action
                + [(38, 256, 100), (100, 256, 100), (100, 256, 2)]      # actor weight grads
                + [(256, 100, 100), (256, 2, 100)])                     # actor input grads
    assert sorted(shapes) == sorted(expected) and len(shapes) == 28
    flops = 2 * sum(m * k * n for m, k, n in shapes)
    # MACs per sample: critic 40*100 + 100*100 + 100 = 14100, actor 38*100 + 100*100 + 200 = 14000
    assert flops == 2 * 256 * (3 * 14100 + 2 * 14000 + 14100 + 10100 + 14100 + 14000 + 10200)
