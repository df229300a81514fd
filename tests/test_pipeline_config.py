"""Hydra composition of every experiment, structured-config errors, agent instantiation."""

from __future__ import annotations

import math
import sys

import pytest
import torch
from _configs import CONF, compose_config
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline import resolve_config
from uav_torchrl.pipeline.agent import build_agent
from uav_torchrl.pipeline.config import world_config

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


def test_every_experiment_file_is_tested():
    assert {"dqn", "ddpg", "robust_ddpg", "td3", "sac", "robust_td3"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_experiment_composes_and_instantiates(name):
    cfg = resolve_config(compose_config(f"+experiment={name}"))
    assert cfg.experiment_name == name
    world = world_config(cfg)
    env = UAVWorldEnv(world, batch_size=2, seed=0)
    agent = build_agent(cfg, world.observation_size, env.action_spec_unbatched, seed=0)
    td = agent.policy(env.reset())
    assert env.action_spec.is_in(td["action"])
    # the pipeline reads none of the env's copies of the world state: it does not pay for them
    assert not world.output_kinematics and "position" not in td.keys() and "state" in td.keys()


@pytest.mark.parametrize("settings", ["ours", "paper"])
def test_paper_defaults(settings):
    """The paper's Section 4.1 values, except the documented deviations
    (docs/modelling-choices.md), which ``+settings=paper`` restores."""
    extra = (["+settings=paper", "algo.exploration_noise=ou", "algo.actor_logit_penalty=0"]
             if settings == "paper" else [])
    cfg = resolve_config(compose_config("+experiment=robust_ddpg", *extra))
    paper = settings == "paper"
    assert cfg.env.world.observation_encoding == ("paper" if paper else "relative")
    assert cfg.algo.target_update_interval == (200 if paper else 1)
    assert cfg.algo.exploration_noise.value == ("ou" if paper else "gaussian")
    assert cfg.exploration.gaussian_sigma == pytest.approx(0.1)
    assert cfg.algo.actor_logit_penalty == pytest.approx(0.0 if paper else 0.01)
    assert cfg.algo.gamma == pytest.approx(0.9)
    assert (cfg.algo.actor_lr, cfg.algo.critic_lr) == (pytest.approx(1e-4), pytest.approx(1e-4))
    assert (cfg.algo.batch_size, cfg.algo.buffer_size) == (256, 10_000 if paper else 1_000_000)
    assert cfg.algo.tau == pytest.approx(0.01)
    assert (cfg.attack.attack_point, cfg.attack.num_candidates) == (4000, 5)
    assert cfg.attack.sigma == pytest.approx(0.5 if paper else 0.05)
    e = cfg.exploration
    assert (e.eps_init, e.eps_min, e.eps_lr, e.eps_grad) == tuple(map(pytest.approx, (0.5, 1e-4, 1e-4, 0.4)))
    assert (e.ou_mu, e.ou_theta, e.ou_sigma) == tuple(map(pytest.approx, (0.0, 0.15, 0.4)))
    assert cfg.env.world.max_steps == 1000 and cfg.env.batch_size == 1
    assert (cfg.trainer.learning_episodes, cfg.trainer.exploiting_episodes) == (5000, 2000)
    assert (cfg.trainer.exploit_sigma_xdot, cfg.trainer.exploit_sigma_psidot_deg) == (10.0, 5.0)
    assert cfg.network.hidden == [100, 100]
    assert all(cfg.tricks[k] for k in ("delayed_learning", "adversarial_attack", "mixed_exploration"))


@pytest.mark.parametrize("extra", [[], ["+settings=paper"]])
def test_disturbed_learning_preset(extra):
    """``+settings=disturbed_learning`` disturbs the learning world at 1.5 x the exploiting
    stage's sigmas and changes nothing else (alone, or beside ``paper`` as a list)."""
    sets = "+settings=[paper,disturbed_learning]" if extra else "+settings=disturbed_learning"
    base = resolve_config(compose_config("+experiment=robust_ddpg", *extra))
    cfg = resolve_config(compose_config("+experiment=robust_ddpg", sets))
    world, t = world_config(cfg), cfg.trainer
    assert (world.sigma_xdot, world.sigma_ydot, world.sigma_psidot_deg) == (
        1.5 * t.exploit_sigma_xdot, 1.5 * t.exploit_sigma_ydot, 1.5 * t.exploit_sigma_psidot_deg)
    assert world_config(base).sigma_xdot == 0.0
    a, b = OmegaConf.to_container(base), OmegaConf.to_container(cfg)
    for k in ("sigma_xdot", "sigma_ydot", "sigma_psidot_deg"):
        a["env"]["world"].pop(k), b["env"]["world"].pop(k)
    assert a == b


@pytest.mark.parametrize("encoding, n_obs", [("paper", 38), ("relative", 43)])
def test_network_shapes_match_the_paper(encoding, n_obs):
    """38 x 100 x 100 x 2 and 40 x 100 x 100 x 1 on eq. (3); 5 more inputs when relative."""
    cfg = resolve_config(compose_config("+experiment=ddpg", f"env.world.observation_encoding={encoding}"))
    env = UAVWorldEnv(world_config(cfg), batch_size=1, seed=0)
    assert env.observation_spec["observation"].shape[-1] == n_obs
    agent = build_agent(cfg, n_obs, env.action_spec_unbatched, seed=0)
    actor_shapes = [tuple(p.shape) for p in agent.loss.actor_network_params.values(True, True)]
    critic_shapes = [tuple(p.shape) for p in agent.loss.value_network_params.values(True, True)]
    assert [s for s in actor_shapes if len(s) == 2] == [(100, n_obs), (100, 100), (2, 100)]
    assert [s for s in critic_shapes if len(s) == 2] == [(100, n_obs + 2), (100, 100), (1, 100)]


def test_dqn_flies_discrete_at_constant_speed():
    """The dqn experiment's agent, exploring in the world its config builds, commands rolls
    in {-1, 0, 1} (actions {0, 1, 2}) and flies at 20 m/s whatever it commands."""
    cfg = resolve_config(compose_config("+experiment=dqn", "env.world.num_threats=0"))
    env = TransformedEnv(UAVWorldEnv(world_config(cfg), batch_size=8, seed=0), InitTracker())
    agent = build_agent(cfg, world_config(cfg).observation_size, env.action_spec_unbatched, seed=0)
    with set_exploration_type(ExplorationType.RANDOM):
        data = env.rollout(12, agent.policy, break_when_any_done=False)
    action = data["action"]
    assert not action.is_floating_point()
    assert set(action.unique().tolist()) == {0, 1, 2}  # eps-greedy visits every command
    speed = data["next", "state", "speed"]
    torch.testing.assert_close(speed, torch.full_like(speed, 20.0))
    # each command is a roll: a_phi = action - 1, low-passed with lambda_phi = 0.3
    roll = data["next", "state", "roll"]
    prev = torch.cat((torch.zeros_like(roll[:, :1]), roll[:, :-1]), dim=1)
    expected = prev + 0.3 * ((action - 1).float() * math.pi / 2 - prev)
    limit = math.radians(80.0)
    torch.testing.assert_close(roll, expected.clamp(-limit, limit), rtol=1e-5, atol=1e-6)


def test_tricks_compose_with_every_algorithm():
    for name in ("ddpg", "td3", "sac", "dqn"):
        cfg = resolve_config(compose_config(f"+experiment={name}", "tricks.delayed_learning=true",
                                      "tricks.adversarial_attack=true", "tricks.mixed_exploration=true"))
        env = UAVWorldEnv(world_config(cfg), batch_size=2, seed=0)
        agent = build_agent(cfg, world_config(cfg).observation_size, env.action_spec_unbatched, seed=0)
        assert agent.exploration is not None and agent.exploration.eps_init == pytest.approx(0.5)


def test_misspelt_key_fails_naming_it():
    with pytest.raises((ConfigAttributeError, ConfigKeyError, ConfigCompositionException),
                       match="learning_episode"):
        compose_config("+experiment=ddpg", "trainer.learning_episode=3")


def test_bad_enum_value_names_allowed_values():
    with pytest.raises(ConfigCompositionException, match="algo.name=ppo") as info:
        compose_config("algo.name=ppo")
    cause = str(info.value.__cause__)
    assert "ppo" in cause and all(name in cause for name in ("dqn", "ddpg", "td3", "sac"))


def test_wrong_type_fails():
    with pytest.raises(ConfigCompositionException, match="env.batch_size=many") as info:
        compose_config("env.batch_size=many")
    assert isinstance(info.value.__cause__, ValidationError)
    assert "env.batch_size" in str(info.value.__cause__)


@pytest.mark.parametrize("override, key", [
    ("env.batch_size=0", "env.batch_size"),
    ("algo.gamma=1.5", "algo.gamma"),
    ("algo.tau=0", "algo.tau"),
    ("trainer.learning_episodes=-1", "trainer.learning_episodes"),
    ("env.world.threat_density=1.5", "threat_density"),
    ("env.world.threat_radius_range=[-1,5]", "threat_radius_range"),
    ("env.world.discrete_actions=true", "discrete_actions"),
])
def test_out_of_range_values_fail_naming_the_key(override, key):
    with pytest.raises(ValueError, match=key):
        resolve_config(compose_config("+experiment=ddpg", override))


def test_schema_round_trip_through_yaml(tmp_path):
    cfg = resolve_config(compose_config("+experiment=robust_td3"))
    path = tmp_path / "c.yaml"
    path.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    again = resolve_config(OmegaConf.load(path))
    assert OmegaConf.to_container(again) == OmegaConf.to_container(cfg)


@pytest.mark.parametrize("backend", ["tensorboard", "wandb", "mlflow"])
def test_a_logger_backend_without_its_package_fails_before_work(tmp_path, monkeypatch, backend):
    monkeypatch.setitem(sys.modules, backend, None)  # `import <backend>` raises ImportError
    from uav_torchrl.pipeline import train

    cfg = compose_config("+experiment=ddpg", f"logger.backend={backend}", f"output_dir={tmp_path / 'run'}")
    with pytest.raises(ValueError, match=f"logger.backend={backend} needs the '{backend}' package: "
                                         f"pip install 'uav_torchrl\\[{backend}\\]'"):
        train(cfg)
    assert not (tmp_path / "run").exists()
