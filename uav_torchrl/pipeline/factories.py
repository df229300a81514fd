"""The pieces of a training run, one ``make_*`` factory each, and :class:`Pipeline` holding them.

Env (``UAVWorldEnv`` + ``StepCounter``, ``RewardSum``, ``InitTracker`` [+ ``AdversarialObservation``]
+ ``NextInput``) -> ``Collector`` -> ``TransitionReplay`` ->
:class:`~uav_torchrl.trainers.DelayedLearning`; the validation worlds, the logger and the progress
bar beside them. :func:`make_pipeline` calls the factories in their one order (the attack and ``NextInput`` need
the agent; the collector needs the attack); :func:`~uav_torchrl.pipeline.train` builds its run
with it, and so do the tools that need a run's pieces without a run directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType

from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.modules import TEACHER_KEY, TeacherMix
from uav_torchrl.modules.teacher_mix import teacher_worlds
from uav_torchrl.pipeline.agent import Agent, build_agent
from uav_torchrl.pipeline.config import world_config
from uav_torchrl.pipeline.evaluator import ValidationWorlds
from uav_torchrl.pipeline.replay_files import ReplayFiles
from uav_torchrl.pipeline.run_logger import RunLogger, open_run_logger
from uav_torchrl.planners import PlannerConfig, make_planner
from uav_torchrl.trainers import DelayedLearning, TransitionReplay, Update
from uav_torchrl.transforms import AdversarialObservation, NextInput

__all__ = ["Pipeline", "BUFFER_KEYS", "make_pipeline", "make_environment", "make_agent",
           "make_attack", "make_next_input", "make_replay_buffer", "make_learner",
           "make_collector", "make_teacher_mix", "make_validation_worlds", "make_logger", "make_progress_bar"]

#: Transition entries kept in the replay buffer.
BUFFER_KEYS = ["observation", "action", ("next", "observation"), ("next", "reward"),
               ("next", "done"), ("next", "terminated"), ("next", "truncated")]


@dataclass
class Pipeline:
    """The pieces of one training run, as the loop, the checkpoints and the outputs use them."""

    env: TransformedEnv
    base: UAVWorldEnv
    agent: Agent
    attack: AdversarialObservation | None
    buffer: TransitionReplay
    buffer_rng: torch.Generator
    learner: DelayedLearning
    collector: Collector
    carry: NextInput
    validation: ValidationWorlds | None
    #: where checkpoints keep the replay rows (``run_dir/replay/``, set by ``train``); without
    #: it a checkpoint holds the rows themselves
    replay_files: ReplayFiles | None = None


def make_pipeline(cfg: DictConfig) -> Pipeline:
    """Every piece of a run of ``cfg`` (resolved). The order is the random streams' order: a
    change of it changes every run."""
    env = make_environment(cfg)
    agent = make_agent(cfg, env)
    attack = make_attack(cfg, env, agent)
    carry = make_next_input(env)
    buffer, buffer_rng = make_replay_buffer(cfg)
    learner = make_learner(cfg, agent, buffer)
    collector = make_collector(cfg, env, agent, attack)
    validation = make_validation_worlds(cfg, env.base_env)
    return Pipeline(env, env.base_env, agent, attack, buffer, buffer_rng, learner, collector, carry,
                    validation)


# ---- environment -----------------------------------------------------------------------------
def make_environment(cfg: DictConfig) -> TransformedEnv:
    """``UAVWorldEnv`` (``env.batch_size`` worlds) with ``StepCounter``, ``RewardSum``, ``InitTracker``."""
    base = UAVWorldEnv(world_config(cfg), batch_size=cfg.env.batch_size, device=torch.device(cfg.device),
                       seed=cfg.seed)
    # episode length and return travel with each world (bookkeeping reads them at done)
    return TransformedEnv(base, Compose(StepCounter(), RewardSum(), InitTracker()))


def make_attack(cfg: DictConfig, env: TransformedEnv, agent: Agent) -> AdversarialObservation | None:
    """With ``tricks.adversarial_attack``: the attack on the agent's observations, appended to
    ``env`` (it counts its own episodes and ends with the last learning episode)."""
    if not cfg.tricks.adversarial_attack:
        return None
    attack = AdversarialObservation(agent.actor, agent.target_critic, sigma=cfg.attack.sigma,
                                    num_candidates=cfg.attack.num_candidates,
                                    attack_from=cfg.attack.attack_point,
                                    attack_until=cfg.trainer.learning_episodes, seed=cfg.seed + 2,
                                    device=torch.device(cfg.device))
    env.append_transform(attack)
    return attack


def make_next_input(env: TransformedEnv) -> NextInput:
    """``NextInput`` appended last (it sees every key): what the collector steps next, for checkpoints."""
    carry = NextInput()
    env.append_transform(carry)
    return carry


# ---- agent -----------------------------------------------------------------------------------
def make_agent(cfg: DictConfig, env: TransformedEnv) -> Agent:
    """The algorithm's actor, critic, loss, optimisers and exploration for ``env``'s specs."""
    obs_dim = env.observation_spec["observation"].shape[-1]
    return build_agent(cfg, obs_dim, env.action_spec_unbatched, seed=cfg.seed,
                       device=torch.device(cfg.device))


# ---- replay buffer and learner ---------------------------------------------------------------
def make_replay_buffer(cfg: DictConfig) -> tuple[TransitionReplay, torch.Generator]:
    """The transition buffer and the generator it samples with (a checkpoint holds both)."""
    device = torch.device(cfg.device)
    buffer_rng = torch.Generator(device=device).manual_seed(cfg.seed + 3)
    # the teacher's rows are marked for its behaviour cloning
    keys = BUFFER_KEYS + ([TEACHER_KEY] if cfg.exploration.teacher_share else [])
    buffer = TransitionReplay(cfg.algo.buffer_size, keys=keys, device=device,
                              generator=buffer_rng, batch_size=cfg.algo.batch_size)
    return buffer, buffer_rng


def make_learner(cfg: DictConfig, agent: Agent, buffer: TransitionReplay) -> DelayedLearning:
    """The update of the agent's loss on ``buffer``, made when ``DelayedLearning``'s schedule asks
    (``mode="episode"`` with the delayed-learning trick, ``mode="step"`` for per-step updates)."""
    update = Update.for_loss(
        agent.loss, agent.optimizers, source=buffer, batch_size=cfg.algo.batch_size,
        tau=cfg.algo.tau, target_update_interval=cfg.algo.target_update_interval,
        policy_delay=cfg.algo.policy_delay if cfg.algo.name.value == "td3" else 1,
        actor_logit_penalty=cfg.algo.actor_logit_penalty, compile=cfg.algo.compile_update,
        bc_weight=cfg.exploration.teacher_bc_weight,
        n_steps=cfg.algo.n_steps, gamma=cfg.algo.gamma,
    )
    return DelayedLearning(
        update, mode="episode" if cfg.tricks.delayed_learning else "step",
        min_buffer_size=max(cfg.algo.learning_starts, 1),
        max_updates_per_call=cfg.trainer.max_updates_per_batch, extend_buffer=True,
        update_ratio=cfg.trainer.utd_ratio,
    )


# ---- collector -------------------------------------------------------------------------------
def make_collector(cfg: DictConfig, env: TransformedEnv, agent: Agent,
                   attack: AdversarialObservation | None) -> Collector:
    """The collector of ``env.batch_size * trainer.steps_per_batch`` frames per batch.

    The tricks are wired where TorchRL expects them, so each batch needs one call
    (learner.on_batch): the attack is an env transform counting its own episodes, the
    buffer gets the clean observations through the collector's postproc, and the
    exploration schedule advances by the frames of each batch in its post-collect hook. With
    ``exploration.teacher_share`` the policy is wrapped by :func:`make_teacher_mix`.
    """
    explore = agent.exploration
    return Collector(
        env, make_teacher_mix(cfg, env, agent.policy),
        frames_per_batch=cfg.env.batch_size * cfg.trainer.steps_per_batch,
        total_frames=-1, exploration_type=ExplorationType.RANDOM,
        postproc=None if attack is None else attack.restore_clean,
        post_collect_hook=None if explore is None else (lambda batch: explore.step(batch.numel())),
    )


def make_teacher_mix(cfg: DictConfig, env: TransformedEnv, policy):
    """``policy``, or with ``exploration.teacher_share > 0`` a :class:`TeacherMix` in which a
    planner of the learning world (``exploration.teacher_*``, seeded ``seed + 4``) flies the
    first ``round(share x env.batch_size)`` worlds while the learner explores."""
    e = cfg.exploration
    k = teacher_worlds(e.teacher_share, cfg.env.batch_size)
    if not k:
        return policy
    planner = PlannerConfig(samples=e.teacher_samples, horizon=e.teacher_horizon, seed=cfg.seed + 4)
    return TeacherMix(policy, make_planner(env.base_env.config, planner, e.teacher_knowledge), k)


# ---- evaluation, logging, progress -----------------------------------------------------------
def make_validation_worlds(cfg: DictConfig, base: UAVWorldEnv) -> ValidationWorlds | None:
    """The worlds the deterministic policy is evaluated on during learning (none without
    ``trainer.eval_every_frames`` or learning episodes)."""
    t = cfg.trainer
    if not (t.eval_every_frames and t.learning_episodes):
        return None
    return ValidationWorlds(base.config, num_worlds=t.eval_worlds, seed=t.eval_seed,
                            noise_seed=t.eval_noise_seed, device=torch.device(cfg.device))


def make_logger(cfg: DictConfig, run_dir: Path, state: dict | None = None, *,
                resumed: bool = False) -> RunLogger:
    """The run's TorchRL logger (``logger.backend``; see :mod:`uav_torchrl.pipeline.run_logger`),
    continuing the logged run ``state`` names (from the checkpoint) on a resume."""
    return open_run_logger(cfg, run_dir, state, resumed=resumed)


def make_progress_bar(cfg: DictConfig, total: int, initial: int):
    """A tqdm bar over the protocol's episodes with ``trainer.progress``, else ``None``."""
    if not cfg.trainer.progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=cfg.experiment_name, unit="ep", dynamic_ncols=True)
