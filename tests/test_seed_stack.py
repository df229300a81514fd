"""SeedStack: S DDPG learners as one update on stacked parameters equal S separate updates."""
import pytest
import torch
from test_update import BATCH, KEYS, N_ROWS, TAU, K, all_tensors, transitions

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.trainers import SeedStack, TransitionReplay, Update

S = 2


def _agents():
    cfg = resolve_config({"algo": {"actor_lr": 1e-3, "critic_lr": 1e-3}})
    spec = UAVWorldEnv(batch_size=1).action_spec_unbatched
    return [build_agent(cfg, 38, spec, seed=s) for s in range(S)]  # different initial weights


def _replays():
    out = []
    for s in range(S):
        replay = TransitionReplay(N_ROWS, keys=KEYS, generator=torch.Generator().manual_seed(10 + s))
        replay.extend(transitions(N_ROWS, seed=s))  # each seed its own data and indices
        out.append(replay)
    return out


def test_stacked_seeds_equal_separate_updates():
    separate = _agents()
    separate_losses = []
    for agent, replay in zip(separate, _replays()):
        opts = {k: torch.optim.Adam([p for g in o.param_groups for p in g["params"]], lr=1e-3,
                                    fused=True) for k, o in agent.optimizers.items()}
        separate_losses.append(Update.for_loss(agent.loss, opts, source=replay, batch_size=BATCH,
                                               tau=TAU, target_update_interval=K).run(10))
    stacked = _agents()
    before = [all_tensors(a.loss) for a in stacked]
    stack = SeedStack([a.loss for a in stacked], _replays(), actor_lr=1e-3, critic_lr=1e-3,
                      batch_size=BATCH, tau=TAU, target_update_interval=K)
    metrics = stack.run(10)
    assert metrics["loss_value"].shape == (S,) and stack.target_updates == 10 // K
    assert stack.num_seeds == S and stack.updates_done == 10
    for key in ("loss_actor", "loss_value"):  # each seed's mean loss over the 10 updates
        torch.testing.assert_close(metrics[key], torch.stack([l[key] for l in separate_losses]),
                                   rtol=1e-5, atol=1e-6, msg=key)
    # the losses keep their weights until write_back
    assert all(torch.equal(v, all_tensors(stacked[0].loss)[k]) for k, v in before[0].items())
    stack.write_back()
    for a, b, init in zip(separate, stacked, before):
        sa, sb = all_tensors(a.loss), all_tensors(b.loss)
        assert any(not torch.equal(sb[k], init[k]) for k in sb if "target" in k)
        for k in sa:  # batched vs. single matmuls: rounding only
            torch.testing.assert_close(sb[k], sa[k], rtol=1e-5, atol=1e-6, msg=k)


def test_defaults_and_the_optimisers_over_the_stacked_tensors():
    stack = SeedStack([a.loss for a in _agents()], _replays())
    assert (stack.batch_size, stack.tau, stack.target_update_interval) == (256, 0.01, 1)
    for name, opt in stack.optimizers.items():
        group = opt.param_groups[0]
        assert (group["lr"], group["eps"], group["fused"]) == (1e-4, 1e-8, True), name
        # one optimiser per network, over [S, ...] tensors
        assert all(p.shape[0] == S for p in group["params"])
    n_actor = len(stack.optimizers["actor"].param_groups[0]["params"])
    n_critic = len(stack.optimizers["critic"].param_groups[0]["params"])
    assert (n_actor, n_critic) == (6, 6)  # three Linear layers each: weight and bias
    custom = SeedStack([a.loss for a in _agents()], _replays(), actor_lr=1e-3, critic_lr=2e-3,
                       adam_eps=1e-6, fused=False)
    assert custom.optimizers["actor"].param_groups[0]["lr"] == 1e-3
    assert custom.optimizers["critic"].param_groups[0]["lr"] == 2e-3
    assert custom.optimizers["actor"].param_groups[0]["eps"] == 1e-6
    assert custom.optimizers["critic"].param_groups[0]["eps"] == 1e-6
    assert not custom.optimizers["critic"].param_groups[0]["fused"]


def test_bad_inputs_are_refused_with_the_counts_or_the_loss_type():
    losses = [a.loss for a in _agents()]
    with pytest.raises(ValueError, match=r"^SeedStack needs one replay per loss, got 2 losses and "
                                         r"1 replays$"):
        SeedStack(losses, _replays()[:1])
    with pytest.raises(ValueError, match=r"^SeedStack needs one replay per loss, got 0 losses and "
                                         r"0 replays$"):
        SeedStack([], [])
    cfg = resolve_config({"algo": {"name": "td3"}})
    spec = UAVWorldEnv(batch_size=1).action_spec_unbatched
    td3 = [build_agent(cfg, 38, spec, seed=s).loss for s in range(S)]
    with pytest.raises(TypeError, match=r"^SeedStack stacks DDPGLoss learners only$"):
        SeedStack(td3, _replays())


@pytest.mark.parametrize("net, message", [
    (lambda: torch.nn.Sequential(torch.nn.Linear(38, 16), torch.nn.LayerNorm(16),
                                 torch.nn.Linear(16, 2)), "stacked seeds: layer LayerNorm"),
    (lambda: torch.nn.Linear(38, 2), "stacked seeds: module Linear"),
])
def test_a_network_it_cannot_stack_is_named(net, message):
    """Only MLP chains of Linear and parameter-free layers stack; anything else is refused
    with the type named, before any update."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import TanhModule
    from torchrl.objectives import DDPGLoss

    from uav_torchrl.modules.tensor_net import _Unsupported
    from uav_torchrl.pipeline.models import q_critic

    spec = UAVWorldEnv(batch_size=1).action_spec_unbatched
    cfg = resolve_config({})
    losses = []
    for _ in range(S):
        actor = TensorDictSequential(
            TensorDictModule(net(), in_keys=["observation"], out_keys=["action_logits"]),
            TanhModule(in_keys=["action_logits"], out_keys=["action"], spec=spec))
        losses.append(DDPGLoss(actor, q_critic(38, spec, cfg.network), delay_actor=True,
                               delay_value=True))
    with pytest.raises(_Unsupported, match="^" + message + "$"):
        SeedStack(losses, _replays())
