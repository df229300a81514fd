"""SeedStack: S DDPG learners as one update on stacked parameters equal S separate updates."""
import torch
from test_update import BATCH, K, KEYS, N_ROWS, TAU, all_tensors, transitions

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.run import resolve_config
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
    for agent, replay in zip(separate, _replays()):
        opts = {k: torch.optim.Adam([p for g in o.param_groups for p in g["params"]], lr=1e-3,
                                    fused=True) for k, o in agent.optimizers.items()}
        Update.for_loss(agent.loss, opts, source=replay, batch_size=BATCH, tau=TAU,
                        target_update_interval=K).run(10)
    stacked = _agents()
    before = [all_tensors(a.loss) for a in stacked]
    stack = SeedStack([a.loss for a in stacked], _replays(), actor_lr=1e-3, critic_lr=1e-3,
                      batch_size=BATCH, tau=TAU, target_update_interval=K)
    metrics = stack.run(10)
    assert metrics["loss_value"].shape == (S,) and stack.target_updates == 10 // K
    # the losses keep their weights until write_back
    assert all(torch.equal(v, all_tensors(stacked[0].loss)[k]) for k, v in before[0].items())
    stack.write_back()
    for a, b, init in zip(separate, stacked, before):
        sa, sb = all_tensors(a.loss), all_tensors(b.loss)
        assert any(not torch.equal(sb[k], init[k]) for k in sb if "target" in k)
        for k in sa:  # batched vs. single matmuls: rounding only
            torch.testing.assert_close(sb[k], sa[k], rtol=1e-5, atol=1e-6, msg=k)
