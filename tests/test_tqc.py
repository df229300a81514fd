"""TQC (``+experiment=tqc``): TorchRL's TQCLoss in the pipeline, its critic file and its n-step targets."""

from __future__ import annotations

import pytest
import torch
from _configs import compose_config, fast_overrides
from tensordict import TensorDict
from torchrl.objectives import TQCLoss

from uav_torchrl.pipeline import load_policy, train
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.pipeline.critic import agent_from_checkpoint
from uav_torchrl.pipeline.export import load_critic
from uav_torchrl.pipeline.factories import make_pipeline
from uav_torchrl.pipeline.validation import ConfigError
from uav_torchrl.trainers.nstep import STEPS_KEY

SMALL = [*fast_overrides(max_steps=30, learning_episodes=8), "env.batch_size=4",
         "trainer.eval_every_frames=0", "algo.tqc_critics=3", "algo.tqc_atoms=7", "algo.tqc_drop=2"]


def _cfg(tmp_path, *extra):
    return compose_config("+experiment=tqc", "+settings=fast", *SMALL, f"output_dir={tmp_path}", *extra)


def test_the_experiment_builds_tqc_with_its_ensemble_and_atoms(tmp_path):
    p = make_pipeline(resolve_config(_cfg(tmp_path)))
    loss = p.agent.loss
    assert type(loss) is TQCLoss and loss.top_quantiles_to_drop_per_net == 2
    assert loss.qvalue_network_params.batch_size == torch.Size([3])
    td = TensorDict({"observation": torch.zeros(5, p.env.observation_spec["observation"].shape[-1]),
                     "action": torch.zeros(5, 2)}, [5])
    assert p.agent.target_critic(td)["state_action_value"].shape == (5, 1)


def test_the_critic_file_values_an_action_by_the_mean_of_every_members_atoms(tmp_path):
    run = train(_cfg(tmp_path))
    actor, world = load_policy(run.run_dir / "policy.pt")
    critic, info = load_critic(run.run_dir / "critic.pt")
    assert info.members == 3
    # the oracle: the loss's own target weights, member by member, outside any vmap
    loss = agent_from_checkpoint(run.run_dir)[0].loss
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"observation": torch.randn(6, world.observation_size, generator=g),
                     "action": torch.rand(6, 2, generator=g)}, [6])
    atoms = []
    for i in range(3):
        with loss.target_qvalue_network_params[i].to_module(loss.qvalue_network):
            atoms.append(loss.qvalue_network(td.clone())["state_action_value"])
    expected = torch.stack(atoms).mean((0, 2)).unsqueeze(-1)
    torch.testing.assert_close(critic(td.clone())["state_action_value"], expected)


def test_an_n_step_target_discounts_by_gamma_to_the_steps(tmp_path):
    p = make_pipeline(resolve_config(_cfg(tmp_path, "algo.gamma=0.9")))
    loss = p.agent.loss
    n, obs = 8, p.env.observation_spec["observation"].shape[-1]
    g = torch.Generator().manual_seed(1)
    batch = TensorDict({
        "observation": torch.randn(n, obs, generator=g), "action": torch.rand(n, 2, generator=g),
        "next": {"observation": torch.randn(n, obs, generator=g),
                 "reward": torch.randn(n, 1, generator=g),
                 "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
    steps = batch.clone().set(STEPS_KEY, torch.full((n, 1), 3))
    torch.manual_seed(2)
    three = loss.compute_target(steps)
    loss.make_value_estimator(gamma=0.9 ** 3)
    torch.manual_seed(2)
    cubed = loss.compute_target(batch.clone())
    torch.testing.assert_close(three, cubed)
    loss.make_value_estimator(gamma=0.9)
    torch.manual_seed(2)
    assert not torch.allclose(loss.compute_target(batch.clone()), three)  # one step is not three


@pytest.mark.parametrize("override,key", [
    ("algo.tqc_drop=7", "algo.tqc_drop=7"),
    ("algo.tqc_atoms=0", "algo.tqc_atoms=0"),
    ("algo.tqc_critics=0", "algo.tqc_critics=0"),
])
def test_bad_tqc_settings_are_one_line_errors_naming_the_key(tmp_path, override, key):
    with pytest.raises(ConfigError) as err:
        train(_cfg(tmp_path, override))
    assert str(err.value).startswith(key) and "\n" not in str(err.value)
