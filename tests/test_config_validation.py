"""Every config key is validated before any work, and the error names the key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from _configs import CONF, compose_config
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from uav_torchrl.pipeline import resolve_config, train
from uav_torchrl.pipeline.validation import RULES

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))


def _compose(*overrides: str):
    return compose_config("+experiment=ddpg", *overrides)


@pytest.fixture(scope="module")
def base():
    """The ddpg experiment, composed once (Hydra composition costs a good part of a second)."""
    return _compose()


@pytest.mark.parametrize("override, message", [
    ("seed=-1", "seed=-1: expected an integer in [0, 2**63)"),
    ("threads=0", "threads=0: expected null or an integer >= 1"),
    ("trainer.exploiting_episodes=-2", "trainer.exploiting_episodes=-2: expected an integer >= 0"),
    ("trainer.checkpoint_every=0", "trainer.checkpoint_every=0: expected an integer >= 1"),
    ("trainer.snapshot_every=-1", "trainer.snapshot_every=-1: expected an integer >= 0"),
    ("trainer.max_updates_per_batch=0", "trainer.max_updates_per_batch=0: expected null or an integer >= 1"),
    ("trainer.exploit_sigma_ydot=-1.0", "trainer.exploit_sigma_ydot=-1.0: expected a finite number >= 0"),
    ("algo.critic_lr=0", "algo.critic_lr=0.0: expected a finite number > 0"),
    ("algo.actor_lr=inf", "algo.actor_lr=inf: expected a finite number"),
    ("algo.adam_eps=nan", "algo.adam_eps=nan: expected a finite number"),
    ("algo.gamma=-0.1", "algo.gamma=-0.1: expected a discount in [0, 1]"),
    ("algo.tau=1.5", "algo.tau=1.5: expected a soft-update factor in (0, 1]"),
    ("algo.buffer_size=0", "algo.buffer_size=0: expected an integer >= 1"),
    ("algo.learning_starts=2000000", "algo.learning_starts=2000000: expected <= algo.buffer_size=1000000"),
    ("algo.loss_function=l3", "algo.loss_function='l3': expected one of l1, l2, smooth_l1"),
    ("algo.policy_noise=-0.2", "algo.policy_noise=-0.2: expected a finite number >= 0"),
    ("algo.policy_delay=0", "algo.policy_delay=0: expected an integer >= 1"),
    ("algo.n_steps=0", "algo.n_steps=0: expected an integer >= 1"),
    ("algo.alpha_init=0", "algo.alpha_init=0.0: expected a finite number > 0"),
    ("attack.sigma=0", "attack.sigma=0.0: expected a finite number > 0"),
    ("attack.num_candidates=0", "attack.num_candidates=0: expected an integer >= 1"),
    ("attack.attack_point=-1", "attack.attack_point=-1: expected an integer >= 0"),
    ("exploration.eps_init=1.5", "exploration.eps_init=1.5: expected a number in [0, 1]"),
    ("exploration.eps_min=0.9", "exploration.eps_min=0.9: expected <= exploration.eps_init=0.5"),
    ("exploration.ou_sigma=-1", "exploration.ou_sigma=-1.0: expected a finite number >= 0"),
    ("exploration.ou_dt=0", "exploration.ou_dt=0.0: expected a finite number > 0"),
    ("exploration.ou_mu=inf", "exploration.ou_mu=inf: expected a finite number"),
    ("exploration.gaussian_sigma=-0.1", "exploration.gaussian_sigma=-0.1: expected a finite number >= 0"),
    ("network.hidden=[100,0]", "network.hidden=[100, 0]: expected a list of layer widths"),
    ("experiment_name=../escape", "experiment_name='../escape': expected a non-empty name without /"),
    ("device=cuda:0", "device='cuda:0': CUDA is not available"),
    ("device=gpu", "device='gpu': not a torch device"),
    ("env.device=nowhere", "env.device='nowhere': not a torch device"),
    ("env.world.num_threats=-1", "env.world.num_threats=-1: expected an integer >= 0"),
    ("env.world.dt=0", "env.world.dt=0.0: expected a finite number > 0"),
])
def test_bad_value_is_refused_naming_the_key(base, override, message):
    if override.startswith("device=cuda"):
        import torch

        if torch.cuda.is_available():
            pytest.skip("CUDA is available here")
    cfg = OmegaConf.merge(base, OmegaConf.from_dotlist([override]))
    with pytest.raises(ValueError, match=re.escape(message)):
        resolve_config(cfg)


@pytest.mark.parametrize("override, key", [
    ("algo.batch_size=big", "algo.batch_size"),
    ("trainer.progress=perhaps", "trainer.progress"),
    ("exploration.ou_theta=fast", "exploration.ou_theta"),
    ("algo.exploration_noise=pink", "algo.exploration_noise"),
    ("network.activation=swish", "network.activation"),
    ("env.batch_size=1.5", "env.batch_size"),
])
def test_wrong_type_or_choice_is_refused_naming_the_key(override, key):
    with pytest.raises(ConfigCompositionException, match=re.escape(override)) as info:
        _compose(override)
    assert key in str(info.value.__cause__)


def test_bad_value_fails_before_any_work(tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(ValueError, match="algo.tau"):
        train(_compose("algo.tau=2", f"output_dir={run_dir}"))
    assert not run_dir.exists()


def test_every_rule_names_a_key_of_the_schema(base):
    cfg = resolve_config(base)
    missing = [k for k in RULES if OmegaConf.select(cfg, k, default="<missing>") == "<missing>"]
    assert missing == []


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_experiment_passes_validation(name):
    resolve_config(compose_config(f"+experiment={name}"))


@pytest.mark.parametrize("override, code, message", [
    ("algo.tau=2", 2, "error: algo.tau=2.0: expected a soft-update factor in (0, 1]"),
    ("resume={tmp}/nowhere", 1, "error: resume={tmp}/nowhere: no such run directory"),
])
def test_cli_reports_a_bad_config_or_file_in_one_line(tmp_path, override, code, message):
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    override, message = override.format(tmp=tmp_path), message.format(tmp=tmp_path)
    out = subprocess.run([sys.executable, "-m", "uav_torchrl.train", "+experiment=ddpg", override,
                          f"output_dir={tmp_path / 'run'}", f"hydra.run.dir={tmp_path / 'hydra'}"],
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(root)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == code, out.stderr
    assert out.stderr.strip().splitlines()[-1] == message and "Traceback" not in out.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("part,other_learner", [("critic", "td3"), ("actor", "sac")])
def test_layer_norm_on_dqn_is_refused_naming_the_key(part, other_learner):
    cfg = compose_config("+experiment=dqn", f"network.{part}_layer_norm=true")
    with pytest.raises(ValueError, match=re.escape(f"network.{part}_layer_norm=True: dqn has no {part}")):
        resolve_config(cfg)
    resolve_config(compose_config(f"+experiment={other_learner}", f"network.{part}_layer_norm=true"))
