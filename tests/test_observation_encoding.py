"""`observation_encoding="relative"`: eq. (3) followed by the target's bearing and distance."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv


@pytest.mark.parametrize("batch", [1, 4])
def test_specs_hold_for_the_relative_encoding(batch):
    env = UAVWorldEnv(batch_size=batch, seed=0, observation_encoding="relative")
    check_env_specs(env)
    assert env.observation_spec["observation"].shape[-1] == 43 == env.config.observation_size


def test_relative_values_are_the_bearing_and_distance_after_the_paper_values():
    paper = UAVWorldEnv(batch_size=16, seed=3)
    rel = UAVWorldEnv(batch_size=16, seed=3, observation_encoding="relative")
    turn = torch.tensor([[0.3, 0.5]]).expand(16, 2)  # the same actions in both

    def policy(td):
        return td.set("action", turn.clone())

    tp = paper.rollout(5, policy, break_when_any_done=False)
    tr = rel.rollout(5, policy, break_when_any_done=False)
    # the worlds are the same: the first 38 values are eq. (3), bit for bit
    torch.testing.assert_close(tr["observation"][..., :38], tp["observation"], rtol=0, atol=0)
    # independent oracle, float64 numpy, per world and step
    pos = tr["position"].double().numpy()
    tgt = tr["target"].double().numpy()
    psi = tr["heading"].double().numpy()[..., 0]
    bearing = np.arctan2(tgt[..., 1] - pos[..., 1], tgt[..., 0] - pos[..., 0]) - psi
    dist = np.hypot(*(tgt - pos).transpose(2, 0, 1)) / math.hypot(300.0, 400.0)
    expected = np.stack([np.cos(psi), np.sin(psi), np.cos(bearing), np.sin(bearing), dist], -1)
    np.testing.assert_allclose(tr["observation"][..., 38:].double().numpy(), expected, atol=2e-5)
    # sign convention: sin > 0 when the target is on the UAV's left (counter-clockwise)
    assert tr["observation"][..., 41].abs().max() > 0.1


def test_unknown_encoding_is_refused_by_name():
    with pytest.raises(ValueError, match="observation_encoding='polar'"):
        UAVWorldConfig(observation_encoding="polar")


def test_exported_policy_of_a_relative_world_loads_with_its_input_size(tmp_path):
    from tensordict import TensorDict

    from uav_torchrl.pipeline import load_policy
    from uav_torchrl.pipeline.export import export_policy
    from uav_torchrl.pipeline.models import deterministic_actor
    from uav_torchrl.pipeline.schema import NetworkConf

    world = UAVWorldConfig(observation_encoding="relative")
    env = UAVWorldEnv(world, batch_size=1, seed=0)
    actor = deterministic_actor(43, env.action_spec_unbatched, NetworkConf())
    export_policy(tmp_path / "p.pt", actor, algorithm="ddpg", network=NetworkConf(), world=world)
    loaded, wcfg = load_policy(tmp_path / "p.pt")
    assert wcfg.observation_encoding == "relative"
    out = loaded(TensorDict({"observation": env.reset()["observation"]}, [1]))
    assert out["action"].shape == (1, 2)
