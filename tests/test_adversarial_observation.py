"""AdversarialObservation (paper Algorithm 2) on stock TorchRL environments only."""
from __future__ import annotations

import copy
import re

import pytest
import torch
from _messages import exact
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import (
    Compose,
    GymEnv,
    InitTracker,
    PendulumEnv,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import ExplorationType, check_env_specs
from torchrl.modules import MLP, Actor, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate

import uav_torchrl.modules.tensor_net as tensor_net
from uav_torchrl.transforms import (
    AdversarialObservation,
    default_clean_key,
    restore_clean_observation,
    target_critic_from_loss,
)

W = torch.tensor([[0.7, -1.3, 0.4]])  # linear actor a = W s, obs dim 3 -> action dim 1
C = 0.25  # closed-form critic Q(s, a) = -(a - c(s))^2 with c(s) = C * s_0


def linear_actor() -> TensorDictModule:
    return TensorDictModule(lambda obs: obs @ W.T, in_keys=["observation"], out_keys=["action"])


def closed_form_critic() -> TensorDictModule:
    return TensorDictModule(
        lambda obs, a: -((a - C * obs[..., :1]) ** 2),
        in_keys=["observation", "action"],
        out_keys=["state_action_value"],
    )


def q_ref(s_clean: torch.Tensor, s_in: torch.Tensor) -> torch.Tensor:
    """Q'(s_clean, mu(s_in)) in closed form, shape [*B]."""
    return -((s_in @ W.T - C * s_clean[..., :1]) ** 2).squeeze(-1)


def make_attack(**kw) -> AdversarialObservation:
    kw.setdefault("attack_from", 0)
    return AdversarialObservation(linear_actor(), closed_form_critic(), **kw)


def clone_gen(g: torch.Generator) -> torch.Generator:
    h = torch.Generator()
    h.set_state(g.get_state())
    return h


def pendulum_batch(n: int = 3) -> SerialEnv:
    return SerialEnv(n, lambda: GymEnv("Pendulum-v1"))


# ------------------------------------------------------------------- semantics
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_choice_is_minimiser_of_sequential_candidates(seed):
    attack = make_attack(seed=seed, sigma=0.5, num_candidates=5)
    s = torch.randn(64, 3, generator=torch.Generator().manual_seed(100 + seed))
    td = TensorDict(observation=s, batch_size=[64])
    # reproduce the transform's own draws from a clone of its generator
    z = torch.randn(5, 64, 3, generator=clone_gen(attack.generator))
    perturbed, q_clean, q_att = attack.attack(td)

    # reference: Algorithm 2, sample by sample, each candidate perturbs the current best
    for b in range(64):
        best, q_best = s[b], q_ref(s[b], s[b])
        candidates, qs = [s[b]], [q_best]
        for i in range(5):
            cand = best + 0.5 * z[i, b]
            q = q_ref(s[b], cand)
            candidates.append(cand)
            qs.append(q)
            if q < q_best:
                best, q_best = cand, q
        argmin = int(torch.stack(qs).argmin())
        torch.testing.assert_close(perturbed["observation"][b], candidates[argmin])
        torch.testing.assert_close(perturbed["observation"][b], best)
        assert q_att[b].item() == pytest.approx(min(q.item() for q in qs), rel=1e-5, abs=1e-6)
    torch.testing.assert_close(q_clean, q_ref(s, s))
    torch.testing.assert_close(q_att, q_ref(s, perturbed["observation"]))
    assert (perturbed["observation"] != s).any(dim=-1).float().mean() > 0.5  # it does attack


def test_attacked_value_never_exceeds_clean():
    attack = make_attack(seed=5, num_candidates=8, sigma=1.0)
    s = torch.randn(4096, 3, generator=torch.Generator().manual_seed(0))
    perturbed, q_clean, q_att = attack.attack(TensorDict(observation=s, batch_size=[4096]))
    assert (q_att <= q_clean).all()
    assert (q_att < q_clean).float().mean() > 0.5
    # the critic is evaluated at the clean state, not the perturbed one
    torch.testing.assert_close(q_att, q_ref(s, perturbed["observation"]))


def test_batched_equals_per_sample():
    attack = make_attack(seed=0)
    s = torch.randn(16, 3, generator=torch.Generator().manual_seed(1))
    z = attack.draw_noise(TensorDict(observation=s, batch_size=[16]))["observation"]
    batched, qc, qa = attack.attack(TensorDict(observation=s, batch_size=[16]), noise=z)
    for b in range(16):
        one, qc1, qa1 = attack.attack(
            TensorDict(observation=s[b : b + 1], batch_size=[1]), noise=z[:, b : b + 1]
        )
        torch.testing.assert_close(one["observation"][0], batched["observation"][b])
        unb, _, qa0 = attack.attack(TensorDict(observation=s[b], batch_size=[]), noise=z[:, b])
        torch.testing.assert_close(unb["observation"], batched["observation"][b])
        torch.testing.assert_close(qa0, qa[b])
        torch.testing.assert_close(qc1[0], qc[b])


def test_seeded_generator_is_reproducible():
    s = TensorDict(observation=torch.randn(8, 3), batch_size=[8])
    a = make_attack(seed=11).attack(s)[0]["observation"]
    b = make_attack(seed=11).attack(s)[0]["observation"]
    c = make_attack(seed=12).attack(s)[0]["observation"]
    torch.testing.assert_close(a, b)
    assert not torch.equal(a, c)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(sigma=-1), "sigma must be > 0, got -1"),
        (dict(num_candidates=0), "num_candidates must be an integer >= 1, got 0"),
        (dict(attack_from=-2), "attack_from must be an integer >= 0, got -2"),
        (dict(in_keys=["a", "b"], clean_keys=["a_c"]), "clean_keys must match in_keys"),
        (dict(candidates_per_pass=0), "candidates_per_pass must be an integer >= 1 or None, got 0"),
        (dict(attack_until=-1), "attack_until must be an integer >= 0 or None, got -1"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_attack(**kwargs)


# ----------------------------------------------------------------- env & specs
def test_check_env_specs_stateless_pendulum():
    # TorchRL's PendulumEnv: observations "th", "thdot" are also the env state
    actor = TensorDictModule(
        lambda th, thdot: (0.5 * th - 0.1 * thdot).unsqueeze(-1),
        in_keys=["th", "thdot"],
        out_keys=["action"],
    )
    critic = TensorDictModule(
        lambda th, thdot, a: -((a - th.unsqueeze(-1)) ** 2),
        in_keys=["th", "thdot", "action"],
        out_keys=["state_action_value"],
    )
    attack = AdversarialObservation(actor, critic, in_keys=["th", "thdot"], attack_from=0, seed=0)
    env = TransformedEnv(PendulumEnv(), attack)
    check_env_specs(env, seed=0)
    assert "th_clean" in env.observation_spec.keys()
    td = env.rollout(6, actor)
    # the wrapped env stepped from the clean state: clean s_{t+1} follows clean s_t
    torch.testing.assert_close(td["next", "th_clean"][:-1], td["th_clean"][1:])
    assert (td["th"] != td["th_clean"]).any()


def test_check_env_specs_batched_gym_pendulum_and_clean_obs_is_true_obs():
    actor = linear_actor()
    env = TransformedEnv(
        pendulum_batch(3), Compose(StepCounter(4), InitTracker(), make_attack(seed=0))
    )
    check_env_specs(env, seed=0)
    td = env.rollout(10, actor, break_when_any_done=False)
    clean, seen = td["observation_clean"], td["observation"]
    # Pendulum-v1 observation is (cos th, sin th, thdot): only the clean one is on the circle
    torch.testing.assert_close(clean[..., 0] ** 2 + clean[..., 1] ** 2, torch.ones(3, 10))
    assert ((seen[..., 0] ** 2 + seen[..., 1] ** 2 - 1).abs() > 1e-3).any()
    # the policy acted on the perturbed observation
    torch.testing.assert_close(td["action"], seen @ W.T)


def uneven_pendulums(lengths=(3, 5)) -> SerialEnv:
    """Worlds whose episodes last ``lengths`` steps: they reset at different steps."""
    return SerialEnv(
        len(lengths),
        [lambda n=n: TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(n)) for n in lengths],
    )


def reference_episode_numbers(lengths, steps):
    """Episode number of each world at each step, numbered by start over all worlds."""
    started, current = len(lengths), list(range(1, len(lengths) + 1))
    out = []
    for t in range(steps):
        out.append(list(current))
        for w, n in enumerate(lengths):
            if (t + 1) % n == 0:  # world w's episode ends at this step: it restarts
                started += 1
                current[w] = started
    return torch.tensor(out).T  # [worlds, steps]


def test_episodes_counted_from_partial_resets_inside_a_batch():
    # The first state of episode A must be attacked even when it starts inside a batch.
    lengths, steps = (3, 5), 16
    # Q'(s, mu(s')) = -|W (s' - s)|^2 < Q'(s, mu(s)) = 0: every perturbation is accepted
    exact = TensorDictModule(lambda obs, a: -((a - obs @ W.T) ** 2),
                             in_keys=["observation", "action"], out_keys=["state_action_value"])
    attack = AdversarialObservation(linear_actor(), exact, seed=0, attack_from=4, attack_until=8)
    env = TransformedEnv(uneven_pendulums(lengths), Compose(InitTracker(), attack))
    collector = Collector(env, linear_actor(), frames_per_batch=2 * steps, total_frames=2 * steps)
    batch = next(iter(collector))
    collector.shutdown()
    episode = batch["episode_index"].squeeze(-1)
    expected = reference_episode_numbers(lengths, steps)
    assert torch.equal(episode, expected)
    attacked = (batch["observation"] != batch["observation_clean"]).any(-1)
    assert torch.equal(attacked, (expected >= 4) & (expected <= 8))
    first_of_a = (expected == 4).int().argmax(-1)  # step where episode 4 starts, per world
    world = int((expected == 4).any(-1).int().argmax())
    assert attacked[world, first_of_a[world]]
    assert int(attack.episodes_started) == int(expected.max())


def test_disable_and_state_dict_keep_the_episode_count():
    actor, critic = linear_actor(), closed_form_critic()
    attack = AdversarialObservation(actor, critic, attack_from=3, seed=0)
    env = TransformedEnv(pendulum_batch(2), attack)
    td = env.reset()  # episodes 1, 2
    torch.testing.assert_close(td["observation"], td["observation_clean"])
    td = env.reset()  # a full reset starts episodes 3, 4
    assert td["episode_index"].flatten().tolist() == [3, 4]
    assert not torch.equal(td["observation"], td["observation_clean"])
    attack.disable()
    td = env.reset()
    torch.testing.assert_close(td["observation"], td["observation_clean"])
    attack.enable()
    # actor / critic are not in the env's state dict; the episode count and generator are
    sd = env.state_dict()
    assert sorted(k.split(".")[-1] for k in sd) == ["_extra_state", "episodes_started"]
    fresh = AdversarialObservation(actor, critic, attack_from=3)
    fresh.load_state_dict(attack.state_dict())
    assert int(fresh.episodes_started) == 6
    s = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    torch.testing.assert_close(fresh.attack(s)[0]["observation"], attack.attack(s)[0]["observation"])
    env2 = TransformedEnv(pendulum_batch(2), fresh)
    fresh.episodes_started.copy_(attack.episodes_started)
    assert env2.reset()["episode_index"].flatten().tolist() == [7, 8]


def test_default_attack_point_is_paper_value():
    attack = AdversarialObservation(linear_actor(), closed_form_critic(), seed=0)
    assert (attack.sigma, attack.num_candidates, attack.attack_from) == (0.5, 5, 4000)
    env = TransformedEnv(GymEnv("Pendulum-v1"), attack)
    attack.episodes_started.fill_(3998)
    td = env.reset()  # episode e = 3999 < A
    assert td["episode_index"].item() == 3999
    torch.testing.assert_close(td["observation"], td["observation_clean"])
    td = env.reset()  # episode e = 4000 >= A
    assert not torch.equal(td["observation"], td["observation_clean"])


@pytest.mark.parametrize("per_pass", [1, 2, 3, 5, None])
@pytest.mark.parametrize("batch", [1, 7, 300])
def test_any_pass_size_is_the_sequential_algorithm(per_pass, batch):
    attack = make_attack(seed=0, num_candidates=5, candidates_per_pass=per_pass)
    s = torch.randn(batch, 3, generator=torch.Generator().manual_seed(batch))
    z = torch.randn(5, batch, 3, generator=torch.Generator().manual_seed(7))
    perturbed, q_clean, q_att = attack.attack(TensorDict(observation=s, batch_size=[batch]), noise=z)
    # reference: Algorithm 2 written as the paper's loop over candidates, all rows at once
    best, q_best = s.clone(), q_ref(s, s)
    for i in range(5):
        cand = best + 0.5 * z[i]
        q = q_ref(s, cand)
        accept = q < q_best
        q_best = torch.where(accept, q, q_best)
        best = torch.where(accept[:, None], cand, best)
    torch.testing.assert_close(perturbed["observation"], best)
    torch.testing.assert_close(q_att, q_best)
    torch.testing.assert_close(q_clean, q_ref(s, s))


# ------------------------------------------------------ replay buffer (Alg. 4)
def test_buffer_stores_clean_observation_and_perturbed_action():
    actor = linear_actor()
    env = TransformedEnv(
        pendulum_batch(2), Compose(StepCounter(5), InitTracker(), make_attack(seed=3))
    )
    collector = Collector(
        env, actor, frames_per_batch=16, total_frames=16, exploration_type=ExplorationType.RANDOM
    )
    batch = next(iter(collector))
    collector.shutdown()
    rb = ReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(restore_clean_observation(batch).reshape(-1))
    stored = rb[:]
    flat = batch.reshape(-1)
    torch.testing.assert_close(stored["observation"], flat["observation_clean"])
    torch.testing.assert_close(stored["next", "observation"], flat["next", "observation_clean"])
    torch.testing.assert_close(stored["action"], flat["observation"] @ W.T)  # mu(s'_t)
    assert not torch.equal(stored["observation"], flat["observation"])
    assert "observation_clean" not in stored.keys()
    # the input batch is left untouched; the attacked obs can be kept on request
    assert "observation_clean" in batch.keys()
    kept = restore_clean_observation(batch, perturbed_keys=["observation_attacked"])
    torch.testing.assert_close(kept["observation_attacked"], batch["observation"])


# -------------------------------------------------------------- target critic
class _Q(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = MLP(in_features=4, out_features=1, num_cells=[8])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, act], -1))


def test_target_critic_from_ddpg_loss_uses_target_params():
    actor = Actor(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"])
    critic = ValueOperator(_Q(), in_keys=["observation", "action"])
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    SoftUpdate(loss, tau=0.01)
    target_q = target_critic_from_loss(loss)
    td = TensorDict(observation=torch.randn(5, 3), action=torch.randn(5, 1), batch_size=[5])
    online = critic(td.clone())["state_action_value"]
    torch.testing.assert_close(target_q(td.clone())["state_action_value"], online)
    loss.target_value_network_params.apply(lambda p: p.data.zero_())  # make Q' == 0
    torch.testing.assert_close(
        target_q(td.clone())["state_action_value"], torch.zeros(5, 1)
    )
    torch.testing.assert_close(critic(td.clone())["state_action_value"], online)  # restored
    SoftUpdate(loss, tau=1.0).step()  # in-place soft update: Q' follows, Q' == Q again
    torch.testing.assert_close(target_q(td.clone())["state_action_value"], online)
    attack = AdversarialObservation(actor, target_q, attack_from=0, seed=0)
    assert not list(attack.parameters())  # nothing registered
    attack.attack(td.exclude("action"))  # runs end to end


def test_target_critic_of_twin_critics_is_their_minimum():
    from torchrl.data import Bounded
    from torchrl.objectives import TD3Loss

    spec = Bounded(-1.0, 1.0, (1,))
    actor = Actor(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"], spec=spec)
    critic = ValueOperator(_Q(), in_keys=["observation", "action"])
    loss = TD3Loss(actor, critic, action_spec=spec, num_qvalue_nets=2)
    params = loss.target_qvalue_network_params
    params[1].apply(lambda p: p.data.mul_(-3.0))  # make the two members differ
    td = TensorDict(observation=torch.randn(2, 6, 3), action=torch.rand(2, 6, 1), batch_size=[2, 6])
    members = []
    for i in range(2):  # reference: each member on its own, by a plain parameter swap
        with params[i].to_module(loss.qvalue_network):
            members.append(loss.qvalue_network(td.clone())["state_action_value"])
    assert not torch.allclose(members[0], members[1])
    got = target_critic_from_loss(loss)(td.clone())["state_action_value"]
    torch.testing.assert_close(got, torch.minimum(*members))


# ------------------------------------------------- switch, state, keys (mutation testing)
def test_enable_disable_switch_forward_and_the_switch_travels_in_the_state_dict():
    s = TensorDict(observation=torch.randn(6, 3), batch_size=[6])
    attack = make_attack(seed=5)
    attack.disable()
    assert attack.enabled is False
    torch.testing.assert_close(attack.forward(s.clone())["observation"], s["observation"])
    attack.enable()
    assert attack.enabled is True
    assert not torch.equal(attack.forward(s.clone())["observation"], s["observation"])
    attack.disable()
    state = attack.get_extra_state()
    assert set(state) == {"enabled", "generator", "generator_device"}
    assert state["enabled"] is False and state["generator_device"] == "cpu"
    assert torch.equal(state["generator"], attack.generator.get_state())
    fresh = make_attack()  # enabled, global RNG: both come from the state
    fresh.load_state_dict(attack.state_dict())
    assert fresh.enabled is False
    assert torch.equal(fresh.generator.get_state(), attack.generator.get_state())
    attack.enable()
    off = make_attack(enabled=False)
    off.load_state_dict(attack.state_dict())
    assert off.enabled is True
    assert make_attack(enabled=False).get_extra_state() == {
        "enabled": False, "generator": None, "generator_device": None}
    # a state without the switch keeps it; one without the device gets a CPU generator
    kept = make_attack()
    kept.set_extra_state({})
    assert kept.enabled is True and kept.generator is None
    kept.set_extra_state({"generator": attack.generator.get_state()})
    assert kept.generator.device == torch.device("cpu")
    assert torch.equal(kept.generator.get_state(), attack.generator.get_state())


def test_a_loaded_state_checks_again_whether_any_world_is_attacked():
    attack = make_attack(attack_from=3, seed=0)
    assert attack._attacked_rows(torch.tensor([[4], [5]])) is not None
    assert attack._all_attacked  # every world past attack_from: no more host reads
    fresh = make_attack(attack_from=3)
    fresh.load_state_dict(attack.state_dict())
    # episodes before attack_from again (a resumed run): no attack, no noise drawn
    before = fresh.generator.get_state()
    assert fresh._attacked_rows(torch.tensor([[1], [2]])) is None
    assert torch.equal(fresh.generator.get_state(), before)


def test_restore_clean_method_uses_the_transforms_clean_keys_and_passes_options():
    attack = make_attack(clean_keys=["obs_true"], seed=1)
    td = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    td["obs_true"] = td["observation"].clone()
    attack.forward(td)  # attacks "observation"; the clean copy stays under obs_true
    out = attack.restore_clean(td, perturbed_keys=["observation_attacked"])
    torch.testing.assert_close(out["observation"], td["obs_true"])
    torch.testing.assert_close(out["observation_attacked"], td["observation"])
    assert "obs_true" not in out.keys()


def test_restore_clean_leaves_the_input_and_drops_both_clean_copies():
    attack = make_attack(seed=1)
    td = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    td["next"] = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    attacked, next_attacked = td["observation"] + 1.0, td["next", "observation"] + 1.0
    clean, next_clean = td["observation"], td["next", "observation"]
    td["observation_clean"], td["next", "observation_clean"] = clean, next_clean
    td["observation"], td["next", "observation"] = attacked, next_attacked
    out = attack.restore_clean(td)
    # the input is untouched (a collector may yield the same preallocated tensordict again)
    assert out is not td and td["observation"] is attacked
    assert td["next", "observation"] is next_attacked
    assert "observation_clean" in td.keys() and ("next", "observation_clean") in td.keys(True)
    assert out["observation"] is clean and out["next", "observation"] is next_clean
    assert "observation_clean" not in out.keys()
    assert ("next", "observation_clean") not in out.keys(True)


def test_target_critic_names_a_network_the_loss_has_no_target_of():
    actor = Actor(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"])
    loss = DDPGLoss(actor, ValueOperator(_Q(), in_keys=["observation", "action"]),
                    delay_actor=True, delay_value=True)
    with pytest.raises(ValueError, match="DDPGLoss has no 'target_qvalue_network_params'.*"
                                         "network_name='qvalue_network'"):
        target_critic_from_loss(loss, "qvalue_network")
    assert target_critic_from_loss(loss).network_name == "value_network"


def test_target_critic_copies_the_critic_once_not_at_every_call(monkeypatch):
    import uav_torchrl.transforms.target_critic as target_critic

    copies = []
    deepcopy = target_critic.copy.deepcopy

    def counting(x, memo=None, *args):
        if memo is None:  # a top-level copy, not deepcopy's own recursion
            copies.append(x)
        return deepcopy(x, memo, *args)

    monkeypatch.setattr(target_critic.copy, "deepcopy", counting)
    actor = Actor(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"])
    critic = ValueOperator(_Q(), in_keys=["observation", "action"])
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    target_q = target_critic_from_loss(loss)
    td = TensorDict(observation=torch.randn(5, 3), action=torch.randn(5, 1), batch_size=[5])
    for _ in range(3):  # the attack calls it at every step: bound once to the target tensors
        target_q(td.clone())
    assert len(copies) == 1


def test_repr_names_the_attack_settings():
    assert repr(make_attack(sigma=0.3, num_candidates=4, attack_from=2, attack_until=9)) == (
        "AdversarialObservation(in_keys=['observation'], clean_keys=['observation_clean'], "
        "sigma=0.3, num_candidates=4, attack_from=2, attack_until=9, enabled=True)")


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_tensor_path_equals_tensordict_path_bit_for_bit(algo, monkeypatch):
    """The pipeline's networks: candidates evaluated on plain tensors (DDPG's single target
    critic) give the TensorDict path's attacked states and values exactly; twin critics
    (TD3) keep the TensorDict path."""
    from tests.test_update import agent_for

    agent, _ = agent_for(algo)
    attack = AdversarialObservation(agent.actor, agent.target_critic, sigma=0.5, num_candidates=5)
    g = torch.Generator().manual_seed(3)
    td = TensorDict({"observation": torch.randn(7, 38, generator=g)}, [7])
    noise = torch.randn(5, 7, 38, generator=g)
    assert (attack._tensor_nets() is not None) is (algo == "ddpg")
    fast = attack.attack(td, noise)
    monkeypatch.setattr(attack, "_tensor_nets", lambda: None)
    slow = attack.attack(td, noise)
    assert torch.equal(fast[0]["observation"], slow[0]["observation"])
    assert torch.equal(fast[1], slow[1]) and torch.equal(fast[2], slow[2])
    assert (fast[2] < fast[1]).any()  # some world was attacked


# ------------------------------------------------- arguments, keys and paths, exactly
@pytest.mark.parametrize("kwargs, message", [
    (dict(sigma=0), "sigma must be > 0, got 0"),
    (dict(num_candidates=True), "num_candidates must be an integer >= 1, got True"),
    (dict(num_candidates=2.5), "num_candidates must be an integer >= 1, got 2.5"),
    (dict(attack_from=True), "attack_from must be an integer >= 0, got True"),
    (dict(attack_from=1.5), "attack_from must be an integer >= 0, got 1.5"),
    (dict(attack_until=True), "attack_until must be an integer >= 0 or None, got True"),
    (dict(attack_until=2.5), "attack_until must be an integer >= 0 or None, got 2.5"),
    (dict(candidates_per_pass=True), "candidates_per_pass must be an integer >= 1 or None, got True"),
    (dict(candidates_per_pass=1.5), "candidates_per_pass must be an integer >= 1 or None, got 1.5"),
    (dict(seed=3, generator=torch.Generator()), "pass either generator or seed, not both (got seed=3)"),
    (dict(in_keys=[]), "in_keys must name at least one observation key, got []"),
    (dict(in_keys=["a", "b"], clean_keys=["a_c"]),
     "clean_keys must match in_keys one to one, got ['a_c'] for ['a', 'b']"),
])
def test_bad_arguments_are_refused_with_the_whole_message(kwargs, message):
    with pytest.raises(ValueError, match=exact(message)):
        make_attack(**kwargs)


def test_arguments_at_their_bounds_are_accepted():
    g = torch.Generator().manual_seed(4)
    attack = make_attack(num_candidates=1, attack_from=0, attack_until=0, candidates_per_pass=1,
                         generator=g)
    assert (attack.num_candidates, attack.attack_from, attack.attack_until,
            attack.candidates_per_pass, attack.generator) == (1, 0, 0, 1, g)


@pytest.mark.parametrize("batch, candidates, per_pass, depth", [
    (1, 5, None, 5), (128, 5, None, 3), (256, 5, None, 2), (257, 5, None, 1), (1, 1, None, 1),
    (4096, 5, None, 1), (1, 9, 2, 2), (1, 3, 7, 3),
])
def test_candidates_per_pass_keep_a_pass_within_max_rows(batch, candidates, per_pass, depth):
    """Depth d: the largest d <= N_a with B * 2**d <= MAX_ROWS_PER_PASS candidate rows beside
    the root's (at least 1), unless ``candidates_per_pass`` sets it (at most N_a)."""
    assert AdversarialObservation.MAX_ROWS_PER_PASS == 1024
    attack = make_attack(num_candidates=candidates, candidates_per_pass=per_pass)
    assert attack._depth(batch) == depth


def test_no_world_past_the_attack_point_gives_no_mask():
    attack = make_attack(attack_from=5)
    assert attack._attacked_rows(torch.tensor([[1], [4]])) is None
    assert attack._attacked_rows(torch.tensor([[1], [5]])).squeeze(-1).tolist() == [False, True]


def _plain_actor(td):  # a callable with no in_keys: the attack hands it every entry
    return td.set("action", td["observation"] @ W.T)


def _plain_critic(td):
    return td.set("state_action_value", -((td["action"] - C * td["observation"][..., :1]) ** 2))


def test_modules_without_in_keys_read_every_entry():
    s = TensorDict(observation=torch.randn(6, 3, generator=torch.Generator().manual_seed(5)), batch_size=[6])
    want = make_attack(seed=7).attack(s)
    got = AdversarialObservation(_plain_actor, _plain_critic, attack_from=0, seed=7).attack(s)
    torch.testing.assert_close(got[0]["observation"], want[0]["observation"], rtol=0, atol=0)
    torch.testing.assert_close(got[2], want[2], rtol=0, atol=0)


def test_an_actor_input_that_is_not_attacked_is_passed_as_it_is():
    """The actor reads the attacked observation and a "goal" entry the attack leaves alone."""
    actor = TensorDictModule(lambda obs, goal: obs @ W.T + goal, in_keys=["observation", "goal"],
                             out_keys=["action"])
    s = torch.randn(6, 3, generator=torch.Generator().manual_seed(6))
    want = make_attack(seed=8).attack(TensorDict(observation=s, batch_size=[6]))
    td = TensorDict(observation=s, goal=torch.zeros(6, 1), batch_size=[6])
    got = AdversarialObservation(actor, closed_form_critic(), attack_from=0, seed=8).attack(td)
    torch.testing.assert_close(got[0]["observation"], want[0]["observation"], rtol=0, atol=0)


def test_two_attacked_keys_take_the_tensordict_path():
    actor = TensorDictModule(lambda a, b: (a + b) @ W.T, in_keys=["a", "b"], out_keys=["action"])
    critic = TensorDictModule(lambda a, b, act: -((act - C * (a + b)[..., :1]) ** 2),
                              in_keys=["a", "b", "action"], out_keys=["state_action_value"])
    attack = AdversarialObservation(actor, critic, in_keys=["a", "b"], attack_from=0, seed=9)
    g = torch.Generator().manual_seed(10)
    td = TensorDict(a=torch.randn(5, 3, generator=g), b=torch.randn(5, 3, generator=g), batch_size=[5])
    assert attack._tensor_nets() is None
    best, q_clean, q_best = attack.attack(td)
    assert set(best) == {"a", "b"} and bool((q_best <= q_clean).all()) and bool((q_best < q_clean).any())


def _ddpg_attack():
    from tests.test_update import agent_for

    agent, _ = agent_for("ddpg")
    with torch.no_grad():  # the target critic apart from the online one
        for p in agent.loss.target_value_network_params.values(True, True):
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    attack = AdversarialObservation(agent.actor, agent.target_critic, sigma=0.5, num_candidates=5)
    g = torch.Generator().manual_seed(11)
    return agent, attack, TensorDict({"observation": torch.randn(7, 38, generator=g)}, [7]), \
        torch.randn(5, 7, 38, generator=g)


def _both_paths(attack, td, noise, monkeypatch):
    fast = attack.attack(td, noise)
    with monkeypatch.context() as m:
        m.setattr(attack, "_tensor_nets", lambda: None)
        slow = attack.attack(td, noise)
    return fast, slow


def test_the_tensor_path_uses_the_target_critic_and_follows_a_new_actor(monkeypatch):
    agent, attack, td, noise = _ddpg_attack()
    fast, slow = _both_paths(attack, td, noise, monkeypatch)
    assert attack._tensor_nets() is not None
    assert torch.equal(fast[2], slow[2]) and torch.equal(fast[0]["observation"], slow[0]["observation"])
    other = copy.deepcopy(agent.actor)
    with torch.no_grad():
        for p in other.parameters():
            p.mul_(-1.0)
    attack.actor = other  # a new module: the tensor networks are rebuilt for it
    assert attack.actor is other and not list(attack.parameters())  # used, not registered
    fast2, slow2 = _both_paths(attack, td, noise, monkeypatch)
    assert torch.equal(fast2[2], slow2[2]) and not torch.equal(fast2[2], fast[2])


def test_the_tensor_networks_are_built_once(monkeypatch):
    _, attack, td, noise = _ddpg_attack()
    built = []
    real = tensor_net._TensorNet
    monkeypatch.setattr(tensor_net, "_TensorNet", lambda *a: built.append(1) or real(*a))
    attack.attack(td, noise)
    attack.attack(td, noise)
    assert len(built) == 2  # mu and Q', at the first call only


def test_the_clean_copy_is_never_the_attacked_tensor():
    """Without an attack the clean key holds a copy: an in-place write into the output (a
    collector's carrier) must not reach the clean values through an alias."""
    attack = make_attack(enabled=False)
    td = TensorDict(observation=torch.randn(4, 3), batch_size=[4])
    attack(td)
    assert td["observation"].data_ptr() != td["observation_clean"].data_ptr()
    torch.testing.assert_close(td["observation"], td["observation_clean"], rtol=0, atol=0)


def test_a_step_without_the_episode_entry_says_what_to_do():
    attack = make_attack()
    with pytest.raises(KeyError, match=re.escape(
            "AdversarialObservation: no 'episode_index' entry in the step input; step the env "
            "from the output of its reset() (or a collector)")):
        attack._step(TensorDict(observation=torch.zeros(2, 3), batch_size=[2]),
                     TensorDict(observation=torch.zeros(2, 3), batch_size=[2]))


def test_a_reset_without_input_or_reset_mask_numbers_every_world():
    for given in (None, TensorDict({}, batch_size=[3])):
        attack = make_attack(attack_from=100)
        out = attack._reset(given, TensorDict(observation=torch.zeros(3, 3), batch_size=[3]))
        assert out["episode_index"].squeeze(-1).tolist() == [1, 2, 3]
        assert int(attack.episodes_started) == 3


def test_inv_puts_the_clean_observation_back_where_there_is_one():
    attack = make_attack()
    td = TensorDict(observation=torch.ones(2, 3), observation_clean=torch.zeros(2, 3), batch_size=[2])
    torch.testing.assert_close(attack._inv_call(td)["observation"], torch.zeros(2, 3))
    td = TensorDict(observation=torch.ones(2, 3), batch_size=[2])
    torch.testing.assert_close(attack._inv_call(td)["observation"], torch.ones(2, 3))


def test_observation_spec_keeps_shape_and_dtype_and_adds_the_episode_counter():
    attack = make_attack()
    spec = Composite(observation=Bounded(-1.0, 1.0, (4, 3), dtype=torch.float64), shape=(4,))
    out = attack.transform_observation_spec(spec.clone())
    assert isinstance(out["observation"], Unbounded)
    assert (out["observation"].shape, out["observation"].dtype) == (torch.Size([4, 3]), torch.float64)
    assert out["observation_clean"] == spec["observation"]
    assert (out["episode_index"].shape, out["episode_index"].dtype) == (torch.Size([4, 1]), torch.int64)


def test_noise_is_drawn_in_the_observations_dtype():
    attack = make_attack(seed=0)
    z = attack.draw_noise(TensorDict(observation=torch.zeros(2, 3, dtype=torch.float64), batch_size=[2]))
    assert z["observation"].dtype == torch.float64 and z["observation"].shape == (5, 2, 3)


def test_default_clean_key_of_a_nested_key():
    assert default_clean_key("observation") == "observation_clean"
    assert default_clean_key(("a", "b", "c")) == ("a", "b", "c_clean")
    assert default_clean_key(["a", "b"]) == ("a", "b_clean")


def test_restore_clean_names_the_missing_clean_entry():
    td = TensorDict(observation=torch.zeros(2, 3), batch_size=[2])
    with pytest.raises(KeyError, match=re.escape(
            "clean observation observation_clean not found; was the data collected with "
            "AdversarialObservation on the env?")):
        restore_clean_observation(td)
    with pytest.raises(ValueError, match=re.escape(
            "perturbed_keys must match in_keys, got ['x', 'y'] for ['observation']")):
        restore_clean_observation(td, perturbed_keys=["x", "y"])


def test_target_critic_of_a_loss_without_targets_says_what_to_enable():
    class NoTargets(nn.Module):  # a critic but no target parameters of it
        value_network = ValueOperator(_Q(), in_keys=["observation", "action"])

    with pytest.raises(ValueError, match=re.escape(
            "cannot find target critic params on NoTargets; pass network_name (the loss needs "
            "delay_value/delay_qvalue=True)")):
        target_critic_from_loss(NoTargets())


def test_target_critic_rebinds_when_the_target_tensors_are_replaced():
    actor = Actor(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"])
    critic = ValueOperator(_Q(), in_keys=["observation", "action"])
    loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    target_q = target_critic_from_loss(loss)
    td = TensorDict(observation=torch.randn(5, 3), action=torch.randn(5, 1), batch_size=[5])
    target_q(td.clone())  # bound to the current target tensors
    params = loss.target_value_network_params
    for key, p in list(params.items(True, True)):
        params.set(key, torch.zeros_like(p))  # new tensors, not an in-place write
    torch.testing.assert_close(target_q(td.clone())["state_action_value"], torch.zeros(5, 1))


def test_the_tensor_networks_follow_replaced_target_tensors(monkeypatch):
    """New target tensors (not an in-place write) are seen by the tensor path at once."""
    agent, attack, td, noise = _ddpg_attack()
    before = attack.attack(td, noise)
    params = agent.loss.target_value_network_params
    g = torch.Generator().manual_seed(12)
    for key, p in list(params.items(True, True)):
        params.set(key, torch.randn(p.shape, generator=g))
    fast, slow = _both_paths(attack, td, noise, monkeypatch)
    assert torch.equal(fast[2], slow[2]) and not torch.equal(fast[2], before[2])


def test_a_critic_without_in_keys_takes_the_tensordict_path():
    s = TensorDict(observation=torch.randn(6, 3, generator=torch.Generator().manual_seed(13)), batch_size=[6])
    attack = AdversarialObservation(linear_actor(), _plain_critic, attack_from=0, seed=7)
    assert attack._tensor_nets() is None
    got, want = attack.attack(s), make_attack(seed=7).attack(s)
    torch.testing.assert_close(got[2], want[2], rtol=0, atol=0)


def test_an_actor_the_tensor_path_refuses_takes_the_tensordict_path():
    class OwnForward(TensorDictModule):  # its own forward: not evaluable on plain tensors
        def forward(self, td, *args, **kwargs):
            return super().forward(td, *args, **kwargs)

    actor = OwnForward(lambda obs: obs @ W.T, in_keys=["observation"], out_keys=["action"])
    attack = AdversarialObservation(actor, closed_form_critic(), attack_from=0, seed=7)
    s = TensorDict(observation=torch.randn(6, 3, generator=torch.Generator().manual_seed(14)), batch_size=[6])
    assert attack._tensor_nets() is None
    torch.testing.assert_close(attack.attack(s)[2], make_attack(seed=7).attack(s)[2], rtol=0, atol=0)
