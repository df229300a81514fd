"""Composing the pipeline's Hydra config in tests: one small, fast protocol shared by the
run-level test files (each picks its own episode counts and cadences).

``fast_overrides`` gives a world of 4 threats and short episodes, a protocol of a few
episodes and a learner that starts at the 16th transition, so a whole ``train()`` takes
seconds. ``compose_config`` composes ``conf/config.yaml`` with overrides the way
``python -m uav_torchrl.train`` does; ``resume`` trains on from a run directory.
"""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from uav_torchrl.pipeline import register_configs, train

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
register_configs()

#: The learner's mini-batch and warm-up of :func:`fast_overrides` (transitions).
BATCH = 16


def fast_overrides(*, max_steps: int, learning_episodes: int | None = None,
                   exploiting_episodes: int = 2, checkpoint_every: int = 2,
                   attack_point: int | None = None) -> list[str]:
    """Overrides of a seconds-long run: 4 threats, episodes of at most ``max_steps`` steps,
    ``learning_episodes`` + ``exploiting_episodes`` episodes (``None``: the experiment's),
    a checkpoint every ``checkpoint_every`` episodes, the attack from ``attack_point``
    (``None``: the experiment's), batch and warm-up :data:`BATCH`, a hard target update
    every 5 updates and a rate window of 3 episodes."""
    out = ["env.world.num_threats=4", f"env.world.max_steps={max_steps}"]
    if learning_episodes is not None:
        out.append(f"trainer.learning_episodes={learning_episodes}")
    out += [f"trainer.exploiting_episodes={exploiting_episodes}", "trainer.progress=false",
            f"trainer.checkpoint_every={checkpoint_every}", f"algo.batch_size={BATCH}",
            f"algo.learning_starts={BATCH}"]
    if attack_point is not None:
        out.append(f"attack.attack_point={attack_point}")
    return out + ["algo.target_update_interval=5", "trainer.rate_window=3"]


def compose_config(*overrides: str) -> DictConfig:
    """``conf/config.yaml`` composed with ``overrides``, as the training CLI composes it."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def resume(run_dir: Path):
    """``python -m uav_torchrl.train resume=<run_dir>``, in process: the run's result."""
    return train(compose_config(f"resume={run_dir}"))
