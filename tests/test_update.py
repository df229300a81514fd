"""The lean update against the stock TorchRL update, and the preallocated replay."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
from torchrl.objectives import SoftUpdate

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.trainers import (
    DDPGObjective,
    LossModuleObjective,
    SACObjective,
    TD3Objective,
    TransitionReplay,
    Update,
    make_objective,
)

N_ROWS, BATCH, K, TAU = 300, 32, 3, 0.05
KEYS = ["observation", "action", ("next", "observation"), ("next", "reward"),
        ("next", "done"), ("next", "terminated"), ("next", "truncated")]


def transitions(n: int, discrete: bool = False, seed: int = 0, obs_dim: int = 38) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    terminated = torch.rand(n, 1, generator=g) < 0.1
    truncated = ~terminated & (torch.rand(n, 1, generator=g) < 0.1)  # done without termination
    action = (torch.randint(0, 3, (n,), generator=g) if discrete
              else torch.rand(n, 2, generator=g) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0]))
    return TensorDict({
        "observation": torch.randn(n, obs_dim, generator=g), "action": action,
        ("next", "observation"): torch.randn(n, obs_dim, generator=g),
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): terminated | truncated, ("next", "terminated"): terminated,
        ("next", "truncated"): truncated,
    }, [n])


def agent_for(algo: str):
    """The pipeline's agent (paper networks 38x100x100x2, 40x100x100x1), seeded identically."""
    over = {"algo": {"name": algo, "actor_lr": 1e-3, "critic_lr": 1e-3}}
    if algo == "td3":  # smoothing noise often beyond noise_clip, so that the clip shows
        over["algo"]["policy_noise"] = 0.5
    if algo == "dqn":
        over["env"] = {"world": {"discrete_actions": True}}
        over["algo"]["epsilon_greedy"] = True
    cfg = resolve_config(over)
    env = UAVWorldEnv(batch_size=1, discrete_actions=algo == "dqn")
    return build_agent(cfg, 38, env.action_spec_unbatched, seed=0), cfg


def adam(agent, **kw):
    return {k: torch.optim.Adam([p for g in o.param_groups for p in g["params"]], lr=1e-3, **kw)
            for k, o in agent.optimizers.items()}


def stock_updates(agent, data, n_updates: int, policy_delay: int) -> None:
    """TorchRL's own path: ReplayBuffer.sample, loss module, torch Adam, SoftUpdate every K."""
    loss = agent.loss
    rb = ReplayBuffer(storage=LazyTensorStorage(N_ROWS), sampler=RandomSampler(), batch_size=BATCH,
                      generator=torch.Generator().manual_seed(7))
    rb.extend(data)
    opts = adam(agent)
    updater = SoftUpdate(loss, tau=TAU)
    for u in range(1, n_updates + 1):
        policy = u % policy_delay == 0
        out = loss(rb.sample())
        keys = [k for k in out.keys() if k.startswith("loss") and (policy or k != "loss_actor")]
        sum(out[k] for k in keys).backward()
        for name, opt in opts.items():
            if policy or name != "actor":
                opt.step()
            opt.zero_grad(set_to_none=True)
        if u % K == 0:
            updater.step()


def lean_updates(agent, data, n_updates: int, policy_delay: int, fast: bool,
                 fused: bool = True) -> Update:
    replay = TransitionReplay(N_ROWS, keys=KEYS, generator=torch.Generator().manual_seed(7))
    replay.extend(data)
    update = Update.for_loss(agent.loss, adam(agent, fused=fused), source=replay, batch_size=BATCH,
                             tau=TAU, target_update_interval=K, policy_delay=policy_delay, fast=fast)
    update.run(n_updates - 4)
    update.run(4)  # two bursts: the index draws and the K / delay phases carry over
    return update


def all_tensors(loss) -> dict:
    return {k: v.detach().clone() for k, v in loss.state_dict().items()}


@pytest.mark.parametrize("algo, fast, objective", [
    ("ddpg", True, DDPGObjective), ("td3", True, TD3Objective),
    ("ddpg", False, LossModuleObjective), ("td3", False, LossModuleObjective),
    ("sac", True, SACObjective), ("sac", False, LossModuleObjective),
    ("dqn", True, LossModuleObjective),
])
def test_lean_update_equals_stock_torchrl(algo, fast, objective):
    """Same parameters and targets after 20 updates as DDPGLoss/TD3Loss/... + Adam + SoftUpdate."""
    n_updates, delay = 20, (2 if algo == "td3" else 1)
    data = transitions(N_ROWS, discrete=algo == "dqn")
    results = []
    for path in ("stock", "lean"):
        agent, _ = agent_for(algo)
        before = all_tensors(agent.loss)
        torch.manual_seed(123)  # TD3's target smoothing noise and SAC's actions: global RNG
        if path == "stock":
            stock_updates(agent, data, n_updates, delay)
        else:
            update = lean_updates(agent, data, n_updates, delay, fast)
            assert type(update.objective) is objective
            assert update.updates_done == n_updates and update.target_updates == n_updates // K
        results.append(all_tensors(agent.loss))
    stock, lean = results
    assert stock.keys() == lean.keys()
    moved = [k for k in stock if not torch.equal(stock[k], before[k])]
    assert any("target" in k for k in moved) and any("target" not in k for k in moved)
    # Rounding-level differences (fused vs. for-loop Adam, two critic calls vs. TorchRL's vmap)
    # reach ~1e-6 where Adam divides a near-zero gradient by its sqrt(v); a wrong index, target
    # or delay moves weights by ~lr = 1e-3.
    for k in stock:
        torch.testing.assert_close(lean[k], stock[k], rtol=1e-5, atol=1e-5, msg=k)


def test_ddpg_lean_update_is_bitwise_the_stock_update_with_the_same_adam():
    """With torch's default (unfused) Adam on both sides, DDPG's fast objective, sampling and
    ``SoftUpdate`` reproduce the stock path bit for bit."""
    data = transitions(N_ROWS)
    results = []
    for path in ("stock", "lean"):
        agent, _ = agent_for("ddpg")
        if path == "stock":
            stock_updates(agent, data, 20, 1)
        else:
            lean_updates(agent, data, 20, 1, fast=True, fused=False)
        results.append(all_tensors(agent.loss))
    for k in results[0]:
        assert torch.equal(results[0][k], results[1][k]), k


def test_td3_critic_only_updates_compute_no_actor_gradient():
    """policy_delay=2: the actor's parameters see a gradient on even updates only."""
    agent, _ = agent_for("td3")
    replay = TransitionReplay(N_ROWS, keys=KEYS)
    replay.extend(transitions(N_ROWS))
    update = Update.for_loss(agent.loss, adam(agent, fused=True), source=replay, batch_size=BATCH,
                             tau=TAU, target_update_interval=K, policy_delay=2)
    calls = []
    actor_param = next(iter(agent.loss.actor_network_params.values(True, True)))
    actor_param.register_hook(lambda g: calls.append(update.updates_done + 1))
    actor_before = agent.loss.actor_network_params.clone()
    update.run(1)
    assert calls == [] and (agent.loss.actor_network_params == actor_before).all()
    update.run(3)
    assert calls == [2, 4]


def test_transition_replay_matches_torchrl_buffer_and_resumes():
    """Ring overwrite order, sampled rows and the index stream match LazyTensorStorage + RandomSampler."""
    cap = 50
    ours = TransitionReplay(cap, keys=KEYS, generator=torch.Generator().manual_seed(3))
    stock = ReplayBuffer(storage=LazyTensorStorage(cap), sampler=RandomSampler(),
                         generator=torch.Generator().manual_seed(3))
    for i, n in enumerate((20, 25, 30)):  # the third batch wraps around
        chunk = transitions(n, seed=i)
        ours.extend(chunk)
        stock.extend(chunk)
    assert len(ours) == len(stock) == cap
    for k in KEYS:
        torch.testing.assert_close(ours[:][k], stock[:][k])
    index = ours.sample_indices(BATCH, 3)  # one draw for three mini-batches
    for i in range(3):
        s = stock.sample(BATCH)
        for k in KEYS:
            torch.testing.assert_close(ours.gather(index[i])[k], s[k])
    state = ours.state_dict()
    resumed = TransitionReplay(cap, keys=KEYS, generator=torch.Generator())
    resumed.load_state_dict(state)
    torch.testing.assert_close(resumed.sample_indices(BATCH), ours.sample_indices(BATCH))
    more = transitions(7, seed=9)
    ours.extend(more)
    resumed.extend(more)
    for k in KEYS:
        torch.testing.assert_close(resumed[:][k], ours[:][k])


def test_transition_replay_bad_input():
    replay = TransitionReplay(10, keys=["observation", ("next", "reward")])
    with pytest.raises(ValueError, match="at least one batch dim"):
        replay.extend(transitions(4)[0])
    with pytest.raises(KeyError, match="reward"):
        replay.extend(transitions(4).exclude(("next", "reward")))
    with pytest.raises(RuntimeError, match="empty"):
        replay.sample_indices(4)
    with pytest.raises(ValueError, match="capacity"):
        TransitionReplay(0)


def test_make_objective_falls_back_for_other_estimators():
    from torchrl.objectives import ValueEstimators

    agent, _ = agent_for("ddpg")
    agent.loss.make_value_estimator(ValueEstimators.TD1, gamma=0.9)
    assert type(make_objective(agent.loss)) is LossModuleObjective


def test_sac_objective_is_used_only_where_it_equals_the_loss():
    """SACLoss variants the tensor objective does not reproduce go through the loss module:
    ``skip_done_states`` (actions drawn only for live next states) and a logit penalty (DDPG
    / TD3 only, refused)."""
    agent, _ = agent_for("sac")
    assert type(make_objective(agent.loss)) is SACObjective
    agent.loss.skip_done_states = True
    assert type(make_objective(agent.loss)) is LossModuleObjective
    agent.loss.skip_done_states = False
    with pytest.raises(ValueError, match="actor_logit_penalty=0.01"):
        make_objective(agent.loss, actor_logit_penalty=0.01)


@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_fast_objectives_report_the_torchrl_loss_names(algo):
    """The metrics of a tensor objective are named as the TorchRL loss names its terms (what
    the pipeline logs); ``policy`` defaults to a full update."""
    agent, _ = agent_for(algo)
    fast = make_objective(agent.loss)
    data = transitions(BATCH)
    batch = {k: data.get(k) for k in fast.select_keys(list(data.keys(True, True)))}
    stock = {k for k in agent.loss(data.clone()).keys() if k.startswith("loss")}
    _, values = fast(batch)
    assert set(values) == set(fast.metric_names) == stock


def test_sac_critic_only_update_draws_only_the_next_actions():
    """``policy=False``: the Q loss alone, from one standard-normal draw of the batch's action
    shape (a' ~ pi(s')); the actor's draw and its losses are skipped."""
    agent, _ = agent_for("sac")
    fast = make_objective(agent.loss)
    data = transitions(BATCH)
    batch = {k: data.get(k) for k in fast.select_keys(list(data.keys(True, True)))}
    torch.manual_seed(3)
    _, values = fast(batch, False)
    after = torch.get_rng_state()
    torch.manual_seed(3)
    torch.randn(BATCH, 2)
    assert set(values) == {"loss_qvalue"} and torch.equal(after, torch.get_rng_state())


@pytest.mark.parametrize("min_alpha, max_alpha", [(0.1, 2.0), (None, 2.0)])
def test_sac_objective_clamps_the_temperature_as_the_loss_does(min_alpha, max_alpha):
    """SACLoss(min_alpha, max_alpha) clamps log(alpha) in place before using it (either bound
    alone too): with log(alpha) outside the range the tensor objective's losses still equal
    the stock's."""
    from torchrl.objectives import SACLoss

    low = min_alpha or 0.0
    for log_alpha in (math.log(5.0), math.log(0.01)):
        agent, cfg = agent_for("sac")
        old = agent.loss
        loss = SACLoss(old.actor_network, old.qvalue_network, num_qvalue_nets=2,
                       min_alpha=min_alpha, max_alpha=max_alpha,
                       action_spec=UAVWorldEnv(batch_size=1).action_spec_unbatched,
                       delay_qvalue=True)
        loss.make_value_estimator(gamma=cfg.algo.gamma)
        data = transitions(BATCH)
        out = []
        for objective in (make_objective(loss), LossModuleObjective(loss)):
            with torch.no_grad():
                loss.log_alpha.fill_(log_alpha)
            batch = (data.clone() if objective.wants_tensordict else
                     {k: data.get(k) for k in objective.select_keys(list(data.keys(True, True)))})
            torch.manual_seed(11)
            out.append({k: v.item() for k, v in objective(batch, True)[1].items()})
            assert low - 1e-6 <= loss.log_alpha.exp().item() <= max_alpha + 1e-6
        assert type(make_objective(loss)) is SACObjective
        assert out[0] == pytest.approx(out[1], rel=1e-6, abs=1e-6)


def test_sac_actor_of_another_distribution_goes_through_the_loss_module():
    """Only a TanhNormal actor is fused; SAC over another distribution (here a Gaussian
    without squashing) is left to the TorchRL loss itself."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor
    from torchrl.objectives import SACLoss

    agent, _ = agent_for("sac")
    net = TensorDictModule(torch.nn.Sequential(MLP(in_features=38, out_features=4, num_cells=[8]),
                                               NormalParamExtractor()),
                           in_keys=["observation"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(net, in_keys=["loc", "scale"], distribution_class=IndependentNormal,
                               spec=UAVWorldEnv(batch_size=1).action_spec_unbatched)
    loss = SACLoss(actor, agent.loss.qvalue_network, num_qvalue_nets=2,
                   action_spec=UAVWorldEnv(batch_size=1).action_spec_unbatched)
    loss.make_value_estimator(gamma=0.9)
    assert type(make_objective(loss)) is LossModuleObjective


def test_sac_with_a_value_network_goes_through_the_loss_module():
    """SACLoss version 1 (a state-value network V besides the Q-networks) is not fused."""
    from torchrl.modules import MLP, ValueOperator
    from torchrl.objectives import SACLoss

    agent, _ = agent_for("sac")
    value = ValueOperator(MLP(in_features=38, out_features=1, num_cells=[8]), ["observation"])
    loss = SACLoss(agent.loss.actor_network, agent.loss.qvalue_network, value_network=value,
                   num_qvalue_nets=2, action_spec=UAVWorldEnv(batch_size=1).action_spec_unbatched)
    loss.make_value_estimator(gamma=0.9)
    assert type(make_objective(loss)) is LossModuleObjective
    assert type(make_objective(agent.loss)) is SACObjective
