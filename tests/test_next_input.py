"""``NextInput`` rebuilds, through public hooks, the tensordict a TorchRL collector steps next."""
from __future__ import annotations

import pytest
import torch

from uav_torchrl.bench.train import experiment_config
from uav_torchrl.pipeline.factories import make_pipeline
from uav_torchrl.transforms import NextInput


@pytest.mark.parametrize("batch_size, max_steps, steps", [(1, 12, 40), (6, 40, 120)])
def test_next_input_is_the_collectors_next_input(batch_size, max_steps, steps):
    """After every batch (resets of all worlds, of some, of none), with the attack and OU noise
    on: the same entries and values as the collector's own carrier (checked against its
    private ``_carrier`` here only)."""
    cfg = experiment_config("robust_ddpg", "attack.attack_point=1", f"env.batch_size={batch_size}",
                            "algo.exploration_noise=ou", f"env.world.max_steps={max_steps}",
                            "env.world.compile_step=false")
    p = make_pipeline(cfg)
    batches = iter(p.collector)
    seen = set()
    for _ in range(steps):
        done = next(batches)["next", "done"][:, -1]
        seen.add("all" if done.all() else "some" if done.any() else "none")
        carrier = p.collector._carrier.exclude("collector")
        rebuilt = p.carry.next_input()
        assert set(rebuilt.keys(True, True)) == set(carrier.keys(True, True))
        for key in carrier.keys(True, True):
            assert torch.equal(rebuilt[key], carrier[key]), key
    p.collector.shutdown()
    assert seen >= ({"all", "none"} if batch_size == 1 else {"some", "none"})


def test_next_input_before_a_step_raises():
    with pytest.raises(RuntimeError,
                       match=r"^NextInput\.next_input\(\): the env has not stepped yet$"):
        NextInput().next_input()


def test_next_input_reads_and_writes_no_key():
    """A pass-through: no in / out keys, so it never renames or transforms an entry."""
    carry = NextInput()
    assert list(carry.in_keys) == [] and list(carry.out_keys) == []


@pytest.mark.parametrize("collector", ["same", "fresh"])
def test_reset_input_keeps_every_entry(collector):
    """The collector's public reset with ``as_reset_input`` puts a saved next input in place,
    in the collector that saved it (moved on since) and in a freshly built one (a resume).
    The saved input is mid-attack: its attacked and clean observations differ, and the fresh
    collector's carrier must not mix them up."""
    # episodes 1-3 (the first reset, when a collector is built) are clean: as in a resume
    # before the attack stage, the fresh collector's carrier starts from unattacked worlds
    cfg = experiment_config("robust_ddpg", "attack.attack_point=4", "env.batch_size=3",
                            "env.world.max_steps=10", "env.world.compile_step=false")
    p = make_pipeline(cfg)
    batches = iter(p.collector)
    for _ in range(15):
        next(batches)
    saved = p.carry.next_input()
    assert not torch.equal(saved["observation"], saved["observation_clean"])
    if collector == "same":
        for _ in range(3):  # move on, then go back
            next(batches)
        target = p
    else:
        target = make_pipeline(cfg)
    target.collector.reset(tensordict=NextInput.as_reset_input(saved))
    carrier = target.collector._carrier.exclude("collector")
    for key in saved.keys(True, True):
        assert torch.equal(carrier[key], saved[key]), key
    p.collector.shutdown()
    target.collector.shutdown()


def test_next_input_follows_the_envs_own_reward_key():
    """An env whose reward is not under ``"reward"`` (renamed by a transform): the rebuilt
    input leaves that key out as the collector's ``step_mdp`` does, reading the env's
    ``reward_keys`` rather than TorchRL's default name."""
    from torchrl.collectors import Collector
    from torchrl.envs import Compose, RenameTransform, StepCounter, TransformedEnv

    from uav_torchrl.envs import UAVWorldEnv

    carry = NextInput()
    env = TransformedEnv(UAVWorldEnv(batch_size=2, seed=0, max_steps=6, compile_step=False),
                         Compose(StepCounter(), RenameTransform(["reward"], ["r"]), carry))
    assert env.reward_keys == ["r"]
    collector = Collector(env, None, frames_per_batch=2, total_frames=-1)
    batches = iter(collector)
    for _ in range(8):
        next(batches)
        carrier = collector._carrier.exclude("collector")
        rebuilt = carry.next_input()
        assert "r" not in rebuilt.keys()
        assert set(rebuilt.keys(True, True)) == set(carrier.keys(True, True))
        for key in carrier.keys(True, True):
            assert torch.equal(rebuilt[key], carrier[key]), key
    collector.shutdown()
