"""Proof that the pipeline learns the paper's task: DDPG on the default paper world.

The default world (24 threats, half of them moving, v_max 45 m/s) with the pipeline's default
settings (docs/modelling-choices.md, the relative observation included); 200 learning
episodes, then the exported policy is re-flown deterministically on 100 fresh worlds that training never saw, beside the
same network before training on the very same worlds. The learnt policy must hit at least 60 %
of them and beat the untrained one by 50 points. For scale (outputs/reference/LEARNING.md):
400-episode DDPG runs with the relative observation hit 93-96 % of their last 100 learning
episodes and 90-93 % of 500 fresh worlds (3 runs); an untrained actor hits ~0 %.
"""

from __future__ import annotations

import pytest
from _configs import compose_config

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline import load_policy, resolve_config, train
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.flights import fly_policy

BUDGET = ["trainer.learning_episodes=200", "trainer.exploiting_episodes=0",
          "trainer.progress=false", "trainer.checkpoint_every=1000"]
FRESH_WORLDS, WORLD_SEED = 100, 10_000


@pytest.mark.slow
def test_ddpg_learns_to_hit_the_target_in_the_paper_world(tmp_path):
    cfg = compose_config("+experiment=ddpg", "seed=0", *BUDGET, f"output_dir={tmp_path}")
    result = train(cfg)
    actor, world = load_policy(result.run_dir / "policy.pt")
    assert world.num_threats == 24 and world.moving_fraction == 0.5 and world.v_max == 45.0
    learnt = fly_policy(actor, world, num_worlds=FRESH_WORLDS, seed=WORLD_SEED)

    rcfg = resolve_config(cfg)
    spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched
    untrained = build_agent(rcfg, world.observation_size, spec, seed=rcfg.seed).actor
    before = fly_policy(untrained, world, num_worlds=FRESH_WORLDS, seed=WORLD_SEED)
    assert learnt.rate("hit") >= 0.6, (learnt.rates(), before.rates(), result.summary)
    assert learnt.rate("hit") - before.rate("hit") >= 0.5, (learnt.rates(), before.rates())
