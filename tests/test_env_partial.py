"""TorchRL's partial steps (``"_step"``) and post-step hooks on the world.

A batch-locked env is trusted to honour ``"_step"`` itself (``EnvBase.step`` passes the mask on
when some worlds step): the worlds not stepped keep their entries with a zero reward, as
TorchRL's own ``_skip_tensordict`` gives for a whole skipped step. ``step_and_maybe_reset``
must then take TorchRL's generic path, as it must with a post-step hook.
"""
from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import ConditionalSkip

from uav_torchrl.envs import UAVWorldEnv

B = 4
STEPPED = torch.tensor([True, False, True, False])


def _twins(seed: int = 3):
    """Two identical envs and their first tensordicts, with the same random actions."""
    envs = [UAVWorldEnv(batch_size=B, seed=seed) for _ in range(2)]
    tds = [env.reset() for env in envs]
    action = torch.rand(B, 2, generator=torch.Generator().manual_seed(seed)) * torch.tensor([1.0, 2.0]) \
        - torch.tensor([0.0, 1.0])
    for td in tds:
        td["action"] = action.clone()
    return envs, tds


def _check_partial(nxt, full, before):
    """Rows of ``STEPPED`` equal the full step's, the others keep ``before`` (reward 0)."""
    for key in full.keys(True, True):
        got, want = nxt[key], full[key]
        assert torch.equal(got[STEPPED], want[STEPPED]), key
        if key == "reward":
            assert torch.equal(got[~STEPPED], torch.zeros_like(got[~STEPPED]))
        else:
            assert torch.equal(got[~STEPPED], before[key][~STEPPED]), key
    assert not torch.equal(full["state", "position"][~STEPPED], before["state", "position"][~STEPPED])


def test_a_partial_step_steps_the_masked_worlds_and_keeps_the_others():
    (env, twin), (td, full_td) = _twins()
    before = td.exclude("action").clone()
    td["_step"] = STEPPED.clone()
    nxt = env.step(td)["next"]
    full = twin.step(full_td)["next"]
    _check_partial(nxt, full, before)


def test_step_and_maybe_reset_with_a_partial_step_takes_the_generic_path():
    (env, twin), (td, full_td) = _twins()
    before = td.exclude("action").clone()
    td["_step"] = STEPPED.clone()
    stepped, _ = env.step_and_maybe_reset(td)
    full, _ = twin.step_and_maybe_reset(full_td)
    _check_partial(stepped["next"], full["next"], before)


def test_step_and_maybe_reset_calls_a_post_step_hook():
    (env, twin), (td, full_td) = _twins()
    calls = []

    def hook(tensordict, tensordict_):
        calls.append(tensordict_["observation"].clone())
        tensordict_["observation"] = tensordict_["observation"] + 1.0
        return tensordict, tensordict_

    env._post_step_mdp_hooks = hook
    _, nxt = env.step_and_maybe_reset(td)
    _, plain = twin.step_and_maybe_reset(full_td)
    assert len(calls) == 1 and torch.equal(calls[0], plain["observation"])
    assert torch.equal(nxt["observation"], plain["observation"] + 1.0)


def test_a_conditional_skip_freezes_the_skipped_worlds_through_a_rollout():
    """Worlds 1 and 3 are skipped at every step: they never move; 0 and 2 fly as in a full
    rollout of the same seed and actions."""
    skip = ~STEPPED
    env = TransformedEnv(UAVWorldEnv(batch_size=B, seed=5, max_steps=40),
                         ConditionalSkip(lambda td: skip.view(td.shape)))
    twin = UAVWorldEnv(batch_size=B, seed=5, max_steps=40)
    actions = torch.rand(30, B, 2, generator=torch.Generator().manual_seed(5)) * 0.5 + 0.25
    td, full = env.reset(), twin.reset()
    start = td["state", "position"].clone()
    for a in actions:
        td["action"], full["action"] = a.clone(), a.clone()
        td, full = env.step(td)["next"], twin.step(full)["next"]
        assert torch.equal(td["state", "position"][skip], start[skip])
        assert torch.equal(td["state", "position"][STEPPED], full["state", "position"][STEPPED])
        assert torch.equal(td["observation"][STEPPED], full["observation"][STEPPED])
    assert not torch.equal(full["state", "position"][skip], start[skip])
