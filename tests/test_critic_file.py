"""critic.pt: the target critic Q' exported for the attacked evaluation, and refused when unsafe."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from _configs import compose_config
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline import export_critic, export_policy, load_critic, resolve_config
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.config import world_config
from uav_torchrl.pipeline.export import critic_companion
from uav_torchrl.pipeline.safe_files import FILE_VERSION, CorruptFileError, UnsafeFileError
from uav_torchrl.transforms import AdversarialObservation, TargetCritic

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


def _agent(name: str):
    cfg = resolve_config(compose_config(f"+experiment={name}"))
    spec = UAVWorldEnv(world_config(cfg), batch_size=1, seed=0).action_spec_unbatched
    agent = build_agent(cfg, world_config(cfg).observation_size, spec, seed=0)
    # Target weights unlike the online ones (and, for twins, unlike each other), as after training.
    target = getattr(agent.loss, TargetCritic(agent.loss).params_name).data
    gen = torch.Generator().manual_seed(1)
    for w in target.values(True, True):
        w.add_(0.3 * torch.randn(w.shape, generator=gen))
    return cfg, agent, spec


def _export(tmp_path: Path, cfg, agent) -> Path:
    return export_critic(tmp_path / "critic.pt", agent.loss, algorithm=cfg.algo.name,
                         network=cfg.network, world=cfg.env.world)


@pytest.mark.parametrize("name, members", [("ddpg", 1), ("td3", 2), ("sac", 2), ("dqn", 1)])
def test_round_trip_gives_the_training_target_critic(tmp_path, name, members):
    cfg, agent, spec = _agent(name)
    critic, info = load_critic(_export(tmp_path, cfg, agent))
    obs_dim = world_config(cfg).observation_size
    assert (info.algorithm.value, info.observation_dim, info.members) == (name, obs_dim, members)
    assert info.action == ({"discrete": True, "size": 3} if name == "dqn" else {"discrete": False, "size": 2})
    td = TensorDict({"observation": torch.randn(64, obs_dim, generator=torch.Generator().manual_seed(2)),
                     "action": spec.rand((64,))}, [64])
    with torch.no_grad():
        want = agent.target_critic(td.clone())["state_action_value"]
        got = critic(td.clone())["state_action_value"]
    assert got.shape == (64, 1)
    assert torch.equal(got, want)


@pytest.mark.parametrize("name, tensor_path", [("ddpg", True), ("td3", False), ("dqn", False)])
def test_the_attack_through_the_file_is_the_attack_through_the_training_loss(tmp_path, name, tensor_path):
    cfg, agent, spec = _agent(name)
    critic, _ = load_critic(_export(tmp_path, cfg, agent))
    obs = torch.randn(16, world_config(cfg).observation_size, generator=torch.Generator().manual_seed(3))
    noise = torch.randn(5, *obs.shape, generator=torch.Generator().manual_seed(4))
    results = []
    for q in (agent.target_critic, critic):
        attack = AdversarialObservation(agent.actor, q, sigma=0.5, num_candidates=5, attack_from=0)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            results.append(attack.attack(TensorDict({"observation": obs}, [16]), noise))
        # DDPG's critic is evaluated on plain tensors (the attack's fast path), as the run's is
        assert (attack._tensor_nets() is not None) == tensor_path
    (got, q0, q1), (want, w0, w1) = results[1], results[0]
    assert torch.equal(got["observation"], want["observation"])
    assert torch.equal(q0, w0) and torch.equal(q1, w1)
    assert not torch.equal(got["observation"], obs)  # the attack did move some observations


def test_a_critic_file_carrying_a_pickle_is_refused_naming_it(tmp_path):
    class Payload:
        def __reduce__(self):
            return (open, (str(tmp_path / "pwned"), "w"))

    path = tmp_path / "seed0.critic.pt"
    torch.save({"uav_torchrl_file": FILE_VERSION, "kind": "critic", "sha256": "", "payload": Payload()},
               path)
    with pytest.raises(UnsafeFileError) as err:
        load_critic(path)
    assert str(err.value).startswith(f"{path}: refused") and "\n" not in str(err.value)
    assert not (tmp_path / "pwned").exists()


def test_a_policy_or_damaged_file_is_not_a_critic(tmp_path):
    cfg, agent, _ = _agent("ddpg")
    policy = export_policy(tmp_path / "policy.pt", agent.actor, algorithm=cfg.algo.name,
                           network=cfg.network, world=cfg.env.world)
    with pytest.raises(CorruptFileError, match=r"policy\.pt: .*kind 'policy'.*expected a critic file"):
        load_critic(policy)
    path = _export(tmp_path, cfg, agent)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError) as err:
        load_critic(path)
    assert str(err.value).startswith(f"{path}: truncated or corrupt") and "\n" not in str(err.value)


def test_the_critic_beside_a_policy():
    assert critic_companion("runs/ddpg/seed0/policy.pt") == Path("runs/ddpg/seed0/critic.pt")
    assert critic_companion("policies/ddpg/seed3.pt") == Path("policies/ddpg/seed3.critic.pt")
