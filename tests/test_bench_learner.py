"""``python -m uav_torchrl.bench learner``: the figures it reports (timings are not checked)."""
import argparse

import pytest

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
    # the tuned stock update is timed beside them; asked not to compile, it says it ran eagerly
    assert figures["stock_tuned_ms"] > 0 and figures["stock_tuned_compiled"] is False
    assert figures["ours_best_over_stock_tuned"] == figures["ours_ms"] / figures["stock_tuned_ms"]
    assert figures["stock_tuned_adam"] in ("fused", "foreach") and "stock_tuned" in figures["cpu_ms"]
    assert "stock_tuned" in table and "EAGER" in table
    floor = figures["floor"]
    assert floor["gemms"] == 28 and floor["floor_ms"] > 0 and "floor" in table
    assert floor["ours_over_floor"] == figures["ours_ms"] / floor["floor_ms"]


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_stock_tuned_update_changes_parameters_and_targets(algo):
    """A few tuned stock updates at tiny sizes move every optimiser's parameters and the soft
    targets; TD3 leaves the actor and the targets alone until its first policy update. Asked to
    compile under UAV_TORCHRL_COMPILE=0 (the test suite's), it runs eagerly and says why."""
    import torch

    from uav_torchrl.bench.stock_tuned import StockTunedUpdate

    agent, cfg = learner._agent(algo, "cpu")
    update = StockTunedUpdate(algo, agent.loss, agent.optimizers, learner._transitions(64, "cpu"),
                              batch_size=16, buffer_size=64, tau=cfg.algo.tau,
                              adam_eps=cfg.algo.adam_eps, policy_delay=cfg.algo.policy_delay,
                              compile=True)
    assert update.compiled is False and "UAV_TORCHRL_COMPILE=0" in update.eager_reason
    assert update.adam == "fused"
    # TorchRL's target copies (buffers "target_<net>_params.*") of the trained parameters
    trained = {n for n, p in agent.loss.named_parameters() if p.requires_grad}
    targets = [t for n, t in agent.loss.named_buffers()
               if n.startswith("target_") and n.removeprefix("target_") in trained]
    assert targets

    def snapshot():
        params = {k: [p.detach().clone() for g in o.param_groups for p in g["params"]
                      if p.requires_grad]  # not the action bounds the actor holds
                  for k, o in update.optimizers.items()}
        return params, [t.clone() for t in targets]

    def moved(before, after):  # every tensor changed
        return all(not torch.equal(a, b) for a, b in zip(before, after))

    def kept(before, after):  # no tensor changed
        return all(torch.equal(a, b) for a, b in zip(before, after))

    start = snapshot()
    update.step()
    one = snapshot()
    assert moved(start[0]["critic"], one[0]["critic"])
    if algo == "td3":  # a critic-only update: no actor step, no soft update
        assert kept(start[0]["actor"], one[0]["actor"]) and kept(start[1], one[1])
    else:
        assert all(moved(start[0][k], one[0][k]) for k in update.optimizers)
        assert moved(start[1], one[1])
    update.step()
    two = snapshot()
    assert all(moved(one[0][k], two[0][k]) for k in update.optimizers)
    # TD3's first soft update: the actor's targets had equalled the actor until now
    assert moved(one[1], two[1])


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
