"""The shared training pipeline: ``train(cfg)`` for every algorithm and trick combination.

Env (``UAVWorldEnv`` + ``StepCounter``, ``RewardSum``, ``InitTracker`` [+ ``AdversarialObservation``])
-> ``Collector`` ->
``TransitionReplay`` -> :class:`~uav_torchrl.trainers.DelayedLearning` (``mode="episode"`` with the
delayed-learning trick, ``mode="step"`` for per-step updates) -> per-episode bookkeeping,
checkpoints, figures, the exported policy and target critic. The protocol is the paper's Experiment I:
``trainer.learning_episodes`` with learning and exploration, then
``trainer.exploiting_episodes`` flown by the deterministic policy under motion disturbances.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.agent import Agent, build_agent
from uav_torchrl.pipeline.checkpoint import load_latest_checkpoint, reconcile_metrics_csv, save_checkpoint
from uav_torchrl.pipeline.episodes import CSV_FIELDS, EpisodeLog
from uav_torchrl.pipeline.evaluator import EvalLog, EvalRow, ValidationWorlds
from uav_torchrl.pipeline.export import CRITIC_FILE, export_critic, export_policy
from uav_torchrl.pipeline.figures import plot_eval_curve, plot_learning_curves
from uav_torchrl.pipeline.guard import FiniteGuard, NonFiniteError, StopSignals
from uav_torchrl.pipeline.guard import describe as describe_nonfinite
from uav_torchrl.pipeline.run_dir import read_json, read_run_config, text_digest
from uav_torchrl.pipeline.safe_files import CorruptFileError, atomic_write_text
from uav_torchrl.pipeline.schema import LoggerBackend, TrainConfig
from uav_torchrl.pipeline.validation import ConfigError, validate
from uav_torchrl.trainers import DelayedLearning, TransitionReplay, Update
from uav_torchrl.transforms import AdversarialObservation, NextInput

__all__ = ["train", "RunResult", "resolve_config", "RUN_FORMAT"]

log = logging.getLogger(__name__)

RUN_FORMAT = "uav_torchrl.run/1"
LEARNING, EXPLOITING = "learning", "exploiting"
#: Transition entries kept in the replay buffer.
BUFFER_KEYS = ["observation", "action", ("next", "observation"), ("next", "reward"),
               ("next", "done"), ("next", "terminated"), ("next", "truncated")]


@dataclass
class RunResult:
    """What :func:`train` returns: the run directory and the summary written there.
    ``interrupted`` names the signal (``"SIGINT"``, ``"SIGTERM"``) that stopped the run early
    (with a checkpoint: continue it with ``resume=run_dir``), else ``None``."""

    run_dir: Path
    summary: dict[str, Any]
    records: list = field(default_factory=list)
    interrupted: str | None = None


# -- configuration -----------------------------------------------------------------------------
def resolve_config(cfg: DictConfig | TrainConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema and check every value; raise before any work is done.

    Raises ``omegaconf`` errors naming the key for unknown keys or wrong types / enum
    values, and :class:`~uav_torchrl.pipeline.validation.ConfigError` (a ``ValueError``)
    naming the key for out-of-range or inconsistent values.
    """
    merged = OmegaConf.merge(OmegaConf.structured(TrainConfig), cfg)
    validate(merged)
    try:
        world_config(merged)  # UAVWorldConfig validates every world value
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err).replace("UAVWorldConfig.", "env.world.", 1)) from None
    _logger_backend(merged)
    discrete = merged.env.world.discrete_actions
    if (merged.algo.name.value == "dqn") != bool(discrete):
        raise ConfigError(f"algo.name={merged.algo.name.value} with env.world.discrete_actions="
                         f"{discrete}: DQN needs discrete actions, the other algorithms continuous")
    return merged


def world_config(cfg: DictConfig) -> UAVWorldConfig:
    values = OmegaConf.to_container(cfg.env.world, resolve=True)
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return UAVWorldConfig.from_overrides(None, **values)


def _run_dir(cfg: DictConfig) -> Path:
    if cfg.output_dir:
        return Path(cfg.output_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):
        stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S-%f")
        return Path("outputs") / cfg.experiment_name / stamp


# -- the pipeline's pieces ------------------------------------------------------------------
@dataclass
class _Pipeline:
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


def _build(cfg: DictConfig) -> _Pipeline:
    device = torch.device(cfg.device)
    base = UAVWorldEnv(world_config(cfg), batch_size=cfg.env.batch_size, device=device,
                       seed=cfg.seed)
    # episode length and return travel with each world (bookkeeping reads them at done)
    env = TransformedEnv(base, Compose(StepCounter(), RewardSum(), InitTracker()))
    obs_dim = env.observation_spec["observation"].shape[-1]
    agent = build_agent(cfg, obs_dim, env.action_spec_unbatched, seed=cfg.seed, device=device)
    attack = None
    if cfg.tricks.adversarial_attack:
        attack = AdversarialObservation(agent.actor, agent.target_critic, sigma=cfg.attack.sigma,
                                        num_candidates=cfg.attack.num_candidates,
                                        attack_from=cfg.attack.attack_point,
                                        attack_until=cfg.trainer.learning_episodes, seed=cfg.seed + 2,
                                        device=device)
        env.append_transform(attack)
    carry = NextInput()  # last: sees every key (checkpoints)
    env.append_transform(carry)
    buffer_rng = torch.Generator(device=device).manual_seed(cfg.seed + 3)
    buffer = TransitionReplay(cfg.algo.buffer_size, keys=BUFFER_KEYS, device=device,
                              generator=buffer_rng, batch_size=cfg.algo.batch_size)
    update = Update.for_loss(
        agent.loss, agent.optimizers, source=buffer, batch_size=cfg.algo.batch_size,
        tau=cfg.algo.tau, target_update_interval=cfg.algo.target_update_interval,
        policy_delay=cfg.algo.policy_delay if cfg.algo.name.value == "td3" else 1,
        actor_logit_penalty=cfg.algo.actor_logit_penalty, compile=cfg.algo.compile_update,
    )
    learner = DelayedLearning(
        update, mode="episode" if cfg.tricks.delayed_learning else "step",
        min_buffer_size=max(cfg.algo.learning_starts, 1),
        max_updates_per_call=cfg.trainer.max_updates_per_batch, extend_buffer=True,
        update_ratio=cfg.trainer.utd_ratio,
    )
    # The tricks are wired where TorchRL expects them, so each batch needs one call
    # (learner.on_batch): the attack is an env transform counting its own episodes, the
    # buffer gets the clean observations through the collector's postproc, and the
    # exploration schedule advances by the frames of each batch in its post-collect hook.
    explore = agent.exploration
    collector = Collector(
        env, agent.policy, frames_per_batch=cfg.env.batch_size * cfg.trainer.steps_per_batch,
        total_frames=-1, exploration_type=ExplorationType.RANDOM,
        postproc=None if attack is None else attack.restore_clean,
        post_collect_hook=None if explore is None else (lambda batch: explore.step(batch.numel())),
    )
    t = cfg.trainer
    validation = None
    if t.eval_every_frames and t.learning_episodes:
        validation = ValidationWorlds(base.config, num_worlds=t.eval_worlds, seed=t.eval_seed,
                                      noise_seed=t.eval_noise_seed, device=device)
    return _Pipeline(env, base, agent, attack, buffer, buffer_rng, learner, collector, carry,
                     validation)


# -- checkpoints -------------------------------------------------------------------------------
def _checkpoint_state(p: _Pipeline, episodes: EpisodeLog, stage: str, extra: dict) -> dict:
    return {
        "format": RUN_FORMAT,
        "stage": stage,
        "episodes": episodes.state_dict(),
        "loss": p.agent.loss.state_dict(),
        "optimizers": {k: o.state_dict() for k, o in p.agent.optimizers.items()},
        "exploration": None if p.agent.exploration is None else p.agent.exploration.state_dict(),
        "attack": None if p.attack is None else p.attack.state_dict(),
        "learner": p.learner.state_dict(),
        "buffer": p.buffer.state_dict(),
        "buffer_rng": p.buffer_rng.get_state(),
        "env": p.base.state_dict(),  # generators, deployment pool, disturbances
        # What the collector steps next: the observation the policy acts on, the worlds
        # ("state"), step counts, returns, the attack's episode numbers and the OU noise.
        "next_input": p.carry.next_input(),
        "collector": p.collector.state_dict(),
        "torch_rng": torch.get_rng_state(),
        **extra,
    }


def _restore(p: _Pipeline, state: dict, episodes: EpisodeLog) -> str:
    p.agent.loss.load_state_dict(state["loss"])
    for k, o in p.agent.optimizers.items():
        o.load_state_dict(state["optimizers"][k])
    p.collector.load_state_dict(state["collector"], strict=False)
    # the collector's public reset puts the saved next input in place (an all-false "_reset"
    # keeps every entry); the transforms' and the env's own state are restored after it
    p.collector.reset(tensordict=NextInput.as_reset_input(state["next_input"]))
    if p.agent.exploration is not None:
        p.agent.exploration.load_state_dict(state["exploration"])
    if p.attack is not None:
        p.attack.load_state_dict(state["attack"])
    p.learner.load_state_dict(state["learner"])
    p.buffer.load_state_dict(state["buffer"])
    p.buffer_rng.set_state(state["buffer_rng"])
    p.base.load_state_dict(state["env"])
    torch.set_rng_state(state["torch_rng"])
    episodes.load_state_dict(state["episodes"])
    return state["stage"]


def _write_checkpoint(run: _Run, p: _Pipeline) -> None:
    writing = time.perf_counter()
    extra = {"wall_clock_s": run.wall, "evals": run.evals.state_dict(),
             "checkpoint_s": run.checkpoint_s}
    save_checkpoint(run.run_dir / "checkpoints", _checkpoint_state(p, run.episodes, run.stage, extra))
    run.episodes.write_csv(run.run_dir / "metrics.csv")
    run.checkpoint_s += time.perf_counter() - writing


# -- outputs -----------------------------------------------------------------------------------
def _make_logger(cfg: DictConfig, run_dir: Path):
    if _logger_backend(cfg) is LoggerBackend.tensorboard:
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name="tensorboard", log_dir=str(run_dir / "logs"))
    from torchrl.record.loggers import CSVLogger

    return CSVLogger(exp_name="csv", log_dir=str(run_dir / "logs"))


def _logger_backend(cfg: DictConfig) -> LoggerBackend:
    backend = LoggerBackend(getattr(cfg.logger.backend, "value", cfg.logger.backend))
    if backend is LoggerBackend.tensorboard:
        try:
            import tensorboard  # noqa: F401
        except ImportError as err:
            raise ConfigError("logger.backend=tensorboard needs the 'tensorboard' package: "
                             "pip install 'uav_torchrl[tensorboard]'") from err
    return backend


def _stage_rates(records: list, stage: str, window: int) -> dict[str, float]:
    rows = [r for r in records if r.stage == stage]
    if stage == LEARNING:
        rows = rows[-window:]
    n = len(rows)
    out = {k: (sum(r.outcome == k for r in rows) / n if n else float("nan"))
           for k in ("hit", "crash", "lost")}
    out["episodes"] = n
    out["mean_return"] = sum(r.ret for r in rows) / n if n else float("nan")
    return out


def _export_policy(path: Path, p: _Pipeline, cfg: DictConfig) -> None:
    export_policy(path, p.agent.actor, algorithm=cfg.algo.name, network=cfg.network,
                  world=cfg.env.world)


def _write_outputs(run_dir: Path, cfg: DictConfig, p: _Pipeline, episodes: EpisodeLog,
                   wall: float, completed: bool, interrupted: str | None = None,
                   stopped: str | None = None, evals: EvalLog | None = None,
                   checkpoint_s: float = 0.0) -> dict:
    episodes.write_csv(run_dir / "metrics.csv")
    recs = episodes.records
    plot_learning_curves(
        {cfg.experiment_name: {"outcome": [r.outcome for r in recs], "ret": [r.ret for r in recs]}},
        run_dir / "learning_curves.png", window=cfg.trainer.rate_window,
        stage_boundary=cfg.trainer.learning_episodes if cfg.trainer.exploiting_episodes else None,
    )
    _export_policy(run_dir / "policy.pt", p, cfg)
    # the attacked evaluation's Q' without the checkpoint (which holds the replay buffer)
    export_critic(run_dir / CRITIC_FILE, p.agent.loss, algorithm=cfg.algo.name,
                  network=cfg.network, world=cfg.env.world)
    summary = {
        "experiment": cfg.experiment_name,
        "completed": completed,
        "interrupted": interrupted,
        "stopped": stopped,
        "episodes": episodes.episodes,
        "updates": p.learner.updates_done,
        "frames": p.learner.frames_seen,
        "wall_clock_s": wall,
        "seconds_per_100_episodes": 100 * wall / max(episodes.episodes, 1),
        "checkpoint_s": checkpoint_s,
        "learning": _stage_rates(recs, LEARNING, cfg.trainer.rate_window),
        "exploiting": _stage_rates(recs, EXPLOITING, cfg.trainer.rate_window),
    }
    if evals is not None and evals.rows:
        summary["validation"] = {"worlds": cfg.trainer.eval_worlds, "seed": cfg.trainer.eval_seed,
                                 "evaluations": len(evals.rows), "seconds": evals.seconds,
                                 "last": asdict(evals.rows[-1]), "best": asdict(evals.best)}
        plot_eval_curve(evals.rows, run_dir / "eval_curve.png",
                        title=f"{cfg.experiment_name}, seed {cfg.seed}: validation worlds "
                              f"({cfg.trainer.eval_worlds})")
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


# -- the loop, in named stages ---------------------------------------------------------------
@dataclass
class _Run:
    """What the stages of :func:`train` share: the run directory, protocol and progress."""

    cfg: DictConfig
    run_dir: Path
    episodes: EpisodeLog
    stage: str
    total: int  # episodes of the protocol
    stop_at: int  # episodes after which this call stops
    stop_after: int | None = None  # the caller's cap on episodes (stop_after_episodes)
    wall_before: float = 0.0  # wall-clock before this process took the run over (resume)
    start: float = field(default_factory=time.perf_counter)
    next_ckpt: int = 0
    next_snapshot: int = 0
    next_eval: int = 0  # frames at which the next evaluation is due (0: none)
    evals: EvalLog = field(default_factory=EvalLog)
    stopped: str | None = None  # why the run ended early: "max_wall_s", "stop_at_hit", "on_eval"
    on_eval: Callable[[EvalRow], bool] | None = None
    checkpoint_s: float = 0.0  # wall-clock spent writing checkpoints (resumes included)
    checked: int = 0  # episodes finished when the guard last found all finite
    metrics: dict = field(default_factory=dict)
    logger: Any = None
    bar: Any = None
    guard: FiniteGuard | None = None
    stop: StopSignals = field(default_factory=StopSignals)

    @property
    def wall(self) -> float:
        return self.wall_before + time.perf_counter() - self.start

    def plan_next_checkpoint(self) -> None:
        every = self.cfg.trainer.checkpoint_every
        self.next_ckpt = (self.episodes.episodes // every + 1) * every

    def count_exploiting_from(self, learnt: int) -> None:
        """The protocol's end: ``exploiting_episodes`` after the ``learnt`` learning episodes.

        With ``B > 1`` worlds the batch that ends the learning stage may finish a few more
        learning episodes than ``trainer.learning_episodes``; the exploiting stage still flies
        its full count."""
        self.total = learnt + self.cfg.trainer.exploiting_episodes
        self.stop_at = self.total if self.stop_after is None else min(self.total, self.stop_after)
        if self.bar is not None:
            self.bar.total = self.total

    def plan_next_eval(self, frames: int) -> None:
        every = self.cfg.trainer.eval_every_frames
        self.next_eval = (frames // every + 1) * every if every else 0

    def plan_next_snapshot(self) -> None:
        every = self.cfg.trainer.snapshot_every
        self.next_snapshot = (self.episodes.episodes // every + 1) * every if every else 0


def _open_run_dir(cfg: DictConfig) -> tuple[DictConfig, Path, dict | None]:
    """Stage 1: a fresh run directory (refusing one that holds a run), or the one to resume."""
    if cfg.resume:
        run_dir = Path(cfg.resume)
        cfg, resume_state = _open_resume(run_dir)
        return cfg, run_dir, resume_state
    run_dir = _run_dir(cfg)
    if (run_dir / "run.json").exists() or (run_dir / "checkpoints").exists():
        raise FileExistsError(f"{run_dir} already holds a uav_torchrl run; continue it with "
                              f"resume={run_dir} or choose another output_dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(cfg, resolve=True)
    atomic_write_text(run_dir / "config.yaml", text)
    atomic_write_text(run_dir / "run.json", json.dumps({"format": RUN_FORMAT,
                                                        "config_sha256": text_digest(text)}))
    return cfg, run_dir, None


def _start(p: _Pipeline, cfg: DictConfig, run_dir: Path, resume_state: dict | None,
           stop_after_episodes: int | None) -> _Run:
    """Stage 3: restore a checkpoint (or start afresh) and set up logging and guards."""
    t = cfg.trainer
    total = t.learning_episodes + t.exploiting_episodes
    run = _Run(cfg, run_dir, EpisodeLog(t.rate_window),
               stage=LEARNING if t.learning_episodes > 0 else EXPLOITING, total=total,
               stop_at=total if stop_after_episodes is None else min(total, stop_after_episodes),
               stop_after=stop_after_episodes)
    if resume_state is not None:
        run.stage = _restore(p, resume_state, run.episodes)
        run.wall_before = resume_state.get("wall_clock_s", 0.0)
        if resume_state.get("evals") is not None:
            run.evals.load_state_dict(resume_state["evals"])
        run.checkpoint_s = resume_state.get("checkpoint_s", 0.0)
        reconcile_metrics_csv(run_dir / "metrics.csv", CSV_FIELDS,
                              [asdict(r) for r in run.episodes.records])
        run.episodes.write_csv(run_dir / "metrics.csv")  # drop rows written after the checkpoint
    else:
        (run_dir / "metrics.csv").unlink(missing_ok=True)
    if run.evals.rows or (run_dir / "eval.csv").exists():
        run.evals.write_csv(run_dir / "eval.csv")  # drop rows written after the checkpoint
    if run.stage == EXPLOITING:
        run.count_exploiting_from(sum(r.stage == LEARNING for r in run.episodes.records))
        _switch_to_exploiting(p, cfg)
    run.logger = _make_logger(cfg, run_dir)
    run.bar = _progress(cfg, run.total, run.episodes.episodes)
    run.plan_next_checkpoint()
    run.plan_next_snapshot()
    run.plan_next_eval(p.learner.frames_seen)
    run.guard = FiniteGuard.for_module(p.agent.loss)
    run.checked = run.episodes.episodes
    run.start = time.perf_counter()
    return run


def _collect(p: _Pipeline, run: _Run):
    """Stage 4: the collector's batches (``[B, T]``), none if the protocol is already done."""
    return iter(()) if run.episodes.episodes >= run.stop_at else iter(p.collector)


def _learn(p: _Pipeline, run: _Run, batch: TensorDictBase) -> None:
    """Stage 5: store the batch and make the updates its schedule asks for (learning stage)."""
    if run.stage == LEARNING:
        run.metrics = p.learner.on_batch(batch)
        run.guard.watch_many("loss ", run.metrics, [k for k in run.metrics if k.startswith("loss")])
    run.guard.watch("observation", batch.get(("next", "observation")))


def _book_keep(p: _Pipeline, run: _Run, batch: TensorDictBase) -> list:
    """Stage 6: record the episodes that ended in the batch (metrics.csv, logger, progress)."""
    explores = run.stage == LEARNING and p.agent.exploration is not None
    epsilon = p.agent.exploration.eps if explores else 0.0  # read only if an episode ended
    episodes = run.episodes
    finished = episodes.update(batch, run.stage, epsilon)
    if finished or run.stop.received:  # the bookkeeping has synchronised anyway
        checked = run.checked
        run.guard.check(lambda: _episodes_span(checked, episodes.episodes, bool(finished),
                                               run.stage, run.run_dir))
        run.checked = episodes.episodes
    if not finished:
        return finished
    # With B > 1 worlds the last batch may finish more episodes than the protocol has.
    finished = finished[: max(run.total - (episodes.episodes - len(finished)), 0)]
    EpisodeLog.append_csv(run.run_dir / "metrics.csv", finished)
    rates = episodes.rates()
    last = finished[-1]
    losses = {k: v for k, v in run.metrics.items() if k.startswith("loss")}
    for name, value in {**{f"{k}_rate": v for k, v in rates.items()}, "return": last.ret,
                        "epsilon": last.epsilon, **losses}.items():
        run.logger.log_scalar(name, value, step=last.episode)
    if run.bar is not None:
        run.bar.update(len(finished))
        run.bar.set_postfix(stage=run.stage, hit=f"{rates['hit']:.2f}", crash=f"{rates['crash']:.2f}",
                            lost=f"{rates['lost']:.2f}", eps=f"{last.epsilon:.3f}")
    return finished


def _snapshot_if_due(p: _Pipeline, run: _Run) -> None:
    """Stage 6b: every ``snapshot_every`` learning episodes, export the policy as it is then
    (``snapshots/policy_ep<episodes>.pt``, readable by ``load_policy`` and the re-flight)."""
    if not run.next_snapshot or run.stage != LEARNING or run.episodes.episodes < run.next_snapshot:
        return
    path = run.run_dir / "snapshots" / f"policy_ep{run.episodes.episodes:05d}.pt"
    path.parent.mkdir(exist_ok=True)
    _export_policy(path, p, run.cfg)
    run.plan_next_snapshot()


def _evaluate(p: _Pipeline, run: _Run) -> None:
    """Stage 6c: fly the deterministic policy on the validation worlds; ``eval.csv``, ``best.pt``,
    the logger; ``trainer.stop_at_hit`` is read here."""
    flying = time.perf_counter()
    rates = p.validation.fly(p.agent.actor)
    run.evals.seconds += time.perf_counter() - flying
    row = EvalRow(frames=p.learner.frames_seen, updates=p.learner.updates_done,
                  episodes=run.episodes.episodes, wall_s=run.wall, **rates)
    if run.evals.add(row):
        _export_policy(run.run_dir / "best.pt", p, run.cfg)
    run.evals.write_csv(run.run_dir / "eval.csv")
    for key, value in rates.items():
        run.logger.log_scalar(f"eval/{key}", value, step=row.frames)
    run.plan_next_eval(row.frames)
    if run.bar is not None:
        run.bar.write(f"eval at {row.frames} frames ({row.wall_s:.0f} s): hit clean "
                      f"{100 * row.clean_hit:.1f} % disturbed {100 * row.disturbed_hit:.1f} %")
    stop_at = run.cfg.trainer.stop_at_hit
    if stop_at is not None and row.disturbed_hit >= stop_at:
        run.stopped = "stop_at_hit"
    elif run.on_eval is not None and run.on_eval(row):
        run.stopped = "on_eval"


def _evaluate_if_due(p: _Pipeline, run: _Run, learning_ends: bool) -> None:
    if p.validation is None or run.stage != LEARNING:
        return
    last = run.evals.rows[-1].frames if run.evals.rows else -1
    if p.learner.frames_seen >= run.next_eval or (learning_ends and last != p.learner.frames_seen):
        _evaluate(p, run)


def _stop_at_wall_limit(p: _Pipeline, run: _Run) -> None:
    """``trainer.max_wall_s``: end the run now, with a last evaluation of the policy."""
    limit = run.cfg.trainer.max_wall_s
    if run.stopped is None and limit is not None and run.wall >= limit:
        _evaluate_if_due(p, run, learning_ends=True)
        run.stopped = "max_wall_s"


def _switch_to_exploiting(p: _Pipeline, cfg: DictConfig) -> None:
    """Stage 7: stop learning and exploring; switch the motion disturbances of Section 4.1 on.

    The attack needs no switch for its own episodes (it ends with the last learning episode,
    ``attack_until``); disabling it also stops it for episodes still running at ``B > 1``.
    """
    t = cfg.trainer
    p.base.set_disturbance(t.exploit_sigma_xdot, t.exploit_sigma_ydot, t.exploit_sigma_psidot_deg)
    p.collector.exploration_type = ExplorationType.DETERMINISTIC
    if p.attack is not None:
        p.attack.disable()


def _checkpoint_if_due(p: _Pipeline, run: _Run, finished: list) -> bool:
    """Stage 8: checkpoint every ``checkpoint_every`` episodes, at the end and on a signal.

    Returns whether the run stops now.
    """
    episodes = run.episodes.episodes
    stops = run.stop.received is not None or run.stopped is not None
    if not finished:  # mid-episode: only a signal or a stop rule stops (the checkpoint holds its state)
        if stops:
            _write_checkpoint(run, p)
        return stops
    if episodes >= run.next_ckpt or episodes >= run.stop_at or stops:
        _write_checkpoint(run, p)
        run.plan_next_checkpoint()
    return episodes >= run.stop_at or stops


def train(cfg: DictConfig | TrainConfig | dict, *, stop_after_episodes: int | None = None,
          on_eval: Callable[[EvalRow], bool] | None = None) -> RunResult:
    """Run (or with ``cfg.resume`` continue) one training run; return its directory and summary.

    The stages, in order: open the run directory, build the pipeline, restore (or start),
    then per collected batch: learn, book-keep, switch to exploiting when the learning
    episodes are done, checkpoint; finally write the outputs. The tricks are part of the
    pipeline built once (see :func:`_build`), not steps of this loop.

    ``stop_after_episodes`` ends the run early after that many episodes in total, with a
    checkpoint, as an interruption would (used to test resuming and to cap time budgets).
    ``on_eval(row)`` is called with every evaluation's :class:`EvalRow` (``eval.csv``); when it
    returns ``True`` the run stops cleanly there, as ``trainer.stop_at_hit`` would (summary
    ``"stopped": "on_eval"``).
    """
    started = time.perf_counter()  # wall time counts building the pipeline too
    cfg, run_dir, resume_state = _open_run_dir(resolve_config(cfg))
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    p = _build(cfg)
    run = _start(p, cfg, run_dir, resume_state, stop_after_episodes)
    run.start = started
    run.on_eval = on_eval
    run.stop.install()
    try:
        for batch in _collect(p, run):
            _learn(p, run, batch)
            finished = _book_keep(p, run, batch)
            if finished:
                _snapshot_if_due(p, run)
            learning_ends = (bool(finished) and run.stage == LEARNING
                             and run.episodes.episodes >= cfg.trainer.learning_episodes)
            _evaluate_if_due(p, run, learning_ends)
            _stop_at_wall_limit(p, run)
            if learning_ends and run.stopped is None:
                run.stage = EXPLOITING
                run.count_exploiting_from(run.episodes.episodes)
                _switch_to_exploiting(p, cfg)
            if _checkpoint_if_due(p, run, finished):
                break
    except Exception as err:
        # A NaN parameter often shows first as an error elsewhere (the env refuses NaN actions).
        bad = [] if isinstance(err, NonFiniteError) else run.guard.bad()
        if bad:
            raise NonFiniteError(describe_nonfinite(
                bad, _episodes_span(run.checked, run.episodes.episodes, False, run.stage, run_dir))) from err
        raise
    finally:
        run.stop.uninstall()
        if run.bar is not None:
            run.bar.close()
        p.collector.shutdown()
    return _finish(p, run)


def _finish(p: _Pipeline, run: _Run) -> RunResult:
    """Stage 9: metrics.csv, figures, exported policy and critic, summary.json."""
    episodes = run.episodes
    del episodes.records[run.total:]
    interrupted = None if run.stop.received is None else run.stop.received.name
    if run.stopped is not None:
        log.warning("%s: stopped by trainer.%s after %d episodes, %d frames, %.0f s (best "
                    "validation row: %s)", run.run_dir, run.stopped, episodes.episodes,
                    p.learner.frames_seen, run.wall, run.evals.best)
    summary = _write_outputs(run.run_dir, run.cfg, p, episodes, run.wall,
                             completed=episodes.episodes >= run.total, interrupted=interrupted,
                             stopped=run.stopped, evals=run.evals, checkpoint_s=run.checkpoint_s)
    return RunResult(run.run_dir, summary, list(episodes.records), interrupted)


def _episodes_span(checked: int, done: int, at_end: bool, stage: str, run_dir: Path) -> str:
    """Where a NaN found now arose: the episodes since the last good check, and what is kept."""
    first, last = checked + 1, done if at_end else done + 1
    span = f"episode {last}" if first >= last else f"episodes {first}-{last}"
    ckpt = run_dir / "checkpoints" / "last.pt"
    kept = f"the last good checkpoint {ckpt} is kept" if ckpt.exists() else "no checkpoint was written"
    return f"during {span} ({stage} stage); the run stopped and {kept}"


def _open_resume(run_dir: Path) -> tuple[DictConfig, dict]:
    if not run_dir.is_dir():
        raise FileNotFoundError(f"resume={run_dir}: no such run directory")
    marker = run_dir / "run.json"
    info = read_json(marker) if marker.exists() else None
    if not isinstance(info, dict) or info.get("format") != RUN_FORMAT:
        raise CorruptFileError(f"resume={run_dir}: not a uav_torchrl run directory (no run.json of "
                         f"format {RUN_FORMAT})")
    cfg = resolve_config(read_run_config(run_dir / "config.yaml", info.get("config_sha256")))
    cfg.resume = None
    try:
        state, ckpt = load_latest_checkpoint(run_dir / "checkpoints", map_location=cfg.device)
    except FileNotFoundError:
        raise FileNotFoundError(f"resume={run_dir}: the run has no checkpoint yet "
                                f"({run_dir / 'checkpoints'})") from None
    if not isinstance(state, dict) or state.get("format") != RUN_FORMAT:
        raise CorruptFileError(f"{ckpt}: not a uav_torchrl checkpoint of format {RUN_FORMAT}")
    log.info("resuming %s from %s", run_dir, ckpt)
    return cfg, state


def _progress(cfg: DictConfig, total: int, initial: int):
    if not cfg.trainer.progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=cfg.experiment_name, unit="ep", dynamic_ncols=True)
