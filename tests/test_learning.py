"""Proof that the pipeline learns: DDPG and Robust-DDPG on an easy world (no threats).

Budget (documented in README "Learning check"): 150 learning episodes, then 30 exploiting
episodes flown by the deterministic policy *with* the exploiting-stage motion disturbances
(sigma_x = sigma_y = 10 m/s, sigma_psi = 5 deg/s). The exploiting hit rate must reach 90 %.
The easy world has no threats and a 100 m minimum start-target distance; learning uses
faster settings than the paper's (lr 1e-3, batch 128, soft update tau = 0.005 after every
update) so that the check fits in CI. Robust-DDPG is attacked from episode 100 on.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from uav_torchrl.pipeline import register_configs, train

CONF = Path(__file__).resolve().parent.parent / "conf"
register_configs()

EASY = [
    "env.world.num_threats=0", "env.world.min_start_target_distance=100",
    "algo.actor_lr=1e-3", "algo.critic_lr=1e-3", "algo.batch_size=128",
    "algo.target_update_interval=1", "algo.tau=0.005",
    "trainer.learning_episodes=150", "trainer.exploiting_episodes=30", "trainer.rate_window=30",
    "trainer.progress=false", "trainer.checkpoint_every=1000", "attack.attack_point=100",
]


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["ddpg", "robust_ddpg"])
def test_learns_to_hit_the_target_on_an_easy_world(tmp_path, experiment):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config",
                      overrides=[f"+experiment={experiment}", *EASY, f"output_dir={tmp_path}"])
    result = train(cfg)
    exploiting = result.summary["exploiting"]
    assert exploiting["episodes"] == 30
    assert exploiting["hit"] >= 0.9, result.summary
