"""The shared training run: ``train(cfg)`` for every algorithm and trick combination.

:func:`train` reads as numbered stages, as TorchRL's sota implementations do: create the run
directory, the env, the agent, the replay buffer and learner, the collector and the validation
worlds (the ``make_*`` factories of :mod:`uav_torchrl.pipeline.factories`), restore from a
checkpoint, then the main loop per collected batch, and finish with the outputs
(:mod:`uav_torchrl.pipeline.outputs`). The stages of the main loop follow it, under banners. The
protocol is the paper's Experiment I: ``trainer.learning_episodes`` with learning and
exploration, then ``trainer.exploiting_episodes`` flown by the deterministic policy under motion
disturbances.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType

from uav_torchrl.modules.teacher_mix import teacher_worlds
from uav_torchrl.pipeline.checkpoint import (
    checkpoint_state,
    reconcile_metrics_csv,
    restore_checkpoint,
    save_checkpoint,
)
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.pipeline.episodes import CSV_FIELDS, EpisodeLog
from uav_torchrl.pipeline.evaluator import EvalLog, EvalRow
from uav_torchrl.pipeline.factories import (
    Pipeline,
    make_logger,
    make_pipeline,
    make_progress_bar,
)
from uav_torchrl.pipeline.guard import FiniteGuard, NonFiniteError, StopSignals
from uav_torchrl.pipeline.guard import describe as describe_nonfinite
from uav_torchrl.pipeline.outputs import EXPLOITING, LEARNING, export_run_policy, write_outputs
from uav_torchrl.pipeline.replay_files import REPLAY_DIR, ReplayFiles
from uav_torchrl.pipeline.run_dir import open_run_dir
from uav_torchrl.pipeline.schema import TrainConfig

__all__ = ["train", "RunResult", "resolve_config"]

log = logging.getLogger(__name__)

@dataclass
class RunResult:
    """What :func:`train` returns: the run directory and the summary written there.
    ``interrupted`` names the signal (``"SIGINT"``, ``"SIGTERM"``) that stopped the run early
    (with a checkpoint: continue it with ``resume=run_dir``), else ``None``."""

    run_dir: Path
    summary: dict[str, Any]
    records: list = field(default_factory=list)
    interrupted: str | None = None


def train(cfg: DictConfig | TrainConfig | dict, *, stop_after_episodes: int | None = None,
          on_eval: Callable[[EvalRow], bool] | None = None) -> RunResult:
    """Run (or with ``cfg.resume`` continue) one training run; return its directory and summary.

    ``stop_after_episodes`` ends the run early after that many episodes in total, with a
    checkpoint, as an interruption would (used to test resuming and to cap time budgets).
    ``on_eval(row)`` is called with every evaluation's :class:`EvalRow` (``eval.csv``); when it
    returns ``True`` the run stops cleanly there, as ``trainer.stop_at_hit`` would (summary
    ``"stopped": "on_eval"``).
    """
    started = time.perf_counter()  # wall time counts building the pipeline too

    # 1. Create the run directory: config.yaml and run.json (or open the run to resume)
    cfg, run_dir, resume_state = open_run_dir(resolve_config(cfg))
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    # 2. Create the pieces (pipeline/factories.py, one make_* each, in this order): the env
    #    (UAVWorldEnv with StepCounter, RewardSum, InitTracker); the agent, then the env
    #    transforms that use it (the adversarial attack, and NextInput last: it sees every key,
    #    for checkpoints); the replay buffer and the learner (the update and its schedule); the
    #    collector (the attack's clean observations and the exploration schedule are its
    #    postproc and post-collect hook); the validation worlds
    p = make_pipeline(cfg)
    p.replay_files = ReplayFiles(run_dir / REPLAY_DIR)  # checkpoints keep the replay rows there

    # 3. Restore from the checkpoint (or start afresh)
    run = _restore_or_start(p, cfg, run_dir, resume_state, stop_after_episodes)

    # 4. Create the logger, the progress bar and the NaN guard; plan checkpoints, snapshots
    #    and evaluations; catch SIGINT / SIGTERM
    _prepare_loop(p, run)
    run.start = started
    run.on_eval = on_eval
    run.stop.install()

    # Main loop: per collected batch learn, book-keep, snapshot, evaluate, switch to
    # exploiting when the learning episodes are done, checkpoint
    try:
        for batch in _collect(p, run):
            _learn(p, run, batch)
            finished = _book_keep(p, run, batch)
            if finished:
                _snapshot_if_due(p, run)
            learning_ends = run.stage == LEARNING and (
                (bool(finished) and run.episodes.episodes >= cfg.trainer.learning_episodes)
                or _frame_budget_spent(p, cfg))
            _evaluate_if_due(p, run, learning_ends)
            _stop_at_wall_limit(p, run)
            if learning_ends and run.stopped is None:
                run.stage = EXPLOITING
                run.count_exploiting_from(run.episodes.episodes)
                _switch_to_exploiting(p, cfg, live=True)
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
        if run.logger is not None:
            run.logger.close()
        p.collector.shutdown()

    # 5. Finish: metrics.csv, figures, exported policy and critic, summary.json
    return _finish(p, run)


# ---- the run's shared state -------------------------------------------------------------------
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
    logger_state: dict | None = None  # the logged run to continue (from the checkpoint)
    resumed: bool = False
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


# ---- restore or start ------------------------------------------------------------------------
def _restore_or_start(p: Pipeline, cfg: DictConfig, run_dir: Path, resume_state: dict | None,
                      stop_after_episodes: int | None) -> _Run:
    """Restore the checkpoint's state (or start afresh); metrics.csv and eval.csv cut to it."""
    t = cfg.trainer
    total = t.learning_episodes + t.exploiting_episodes
    teacher = teacher_worlds(cfg.exploration.teacher_share, cfg.env.batch_size)
    run = _Run(cfg, run_dir, EpisodeLog(t.rate_window, teacher),
               stage=LEARNING if t.learning_episodes > 0 else EXPLOITING, total=total,
               stop_at=total if stop_after_episodes is None else min(total, stop_after_episodes),
               stop_after=stop_after_episodes)
    if resume_state is not None:
        run.stage = restore_checkpoint(p, resume_state, run.episodes)
        run.resumed = True
        run.logger_state = resume_state.get("logger")  # None: a checkpoint from before the logger's state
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
    return run


def _prepare_loop(p: Pipeline, run: _Run) -> None:
    """The logger, the progress bar, the plans of checkpoints, snapshots and evaluations, the guard."""
    run.logger = make_logger(run.cfg, run.run_dir, run.logger_state, resumed=run.resumed)
    run.bar = make_progress_bar(run.cfg, run.total, run.episodes.episodes)
    run.plan_next_checkpoint()
    run.plan_next_snapshot()
    run.plan_next_eval(p.learner.frames_seen)
    run.guard = FiniteGuard.for_module(p.agent.loss)
    run.checked = run.episodes.episodes


# ---- stages of the main loop ------------------------------------------------------------------
def _collect(p: Pipeline, run: _Run):
    """The collector's batches (``[B, T]``), none if the protocol is already done."""
    return iter(()) if run.episodes.episodes >= run.stop_at else iter(p.collector)


def _learn(p: Pipeline, run: _Run, batch: TensorDictBase) -> None:
    """Store the batch and make the updates its schedule asks for (learning stage)."""
    if run.stage == LEARNING:
        run.metrics = p.learner.on_batch(batch)
        run.guard.watch_many("loss ", run.metrics, [k for k in run.metrics if k.startswith("loss")])
    run.guard.watch("observation", batch.get(("next", "observation")))


def _book_keep(p: Pipeline, run: _Run, batch: TensorDictBase) -> list:
    """Record the episodes that ended in the batch (metrics.csv, logger, progress)."""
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
    run.logger.log_scalars({**{f"{k}_rate": v for k, v in rates.items()}, "return": last.ret,
                            "epsilon": last.epsilon, **losses}, step=last.episode)
    if run.bar is not None:
        run.bar.update(len(finished))
        run.bar.set_postfix(stage=run.stage, hit=f"{rates['hit']:.2f}", crash=f"{rates['crash']:.2f}",
                            lost=f"{rates['lost']:.2f}", eps=f"{last.epsilon:.3f}")
    return finished


def _snapshot_if_due(p: Pipeline, run: _Run) -> None:
    """Every ``snapshot_every`` learning episodes, export the policy as it is then
    (``snapshots/policy_ep<episodes>.pt``, readable by ``load_policy`` and the re-flight)."""
    if not run.next_snapshot or run.stage != LEARNING or run.episodes.episodes < run.next_snapshot:
        return
    path = run.run_dir / "snapshots" / f"policy_ep{run.episodes.episodes:05d}.pt"
    path.parent.mkdir(exist_ok=True)
    export_run_policy(path, p, run.cfg)
    run.plan_next_snapshot()


def _evaluate(p: Pipeline, run: _Run) -> None:
    """Fly the deterministic policy on the validation worlds; ``eval.csv``, ``best.pt``,
    the logger; ``trainer.stop_at_hit`` is read here."""
    flying = time.perf_counter()
    rates = p.validation.fly(p.agent.actor)
    run.evals.seconds += time.perf_counter() - flying
    row = EvalRow(frames=p.learner.frames_seen, updates=p.learner.updates_done,
                  episodes=run.episodes.episodes, wall_s=run.wall, **rates)
    if run.evals.add(row):
        export_run_policy(run.run_dir / "best.pt", p, run.cfg)
    run.evals.write_csv(run.run_dir / "eval.csv")
    run.logger.log_scalars({f"eval/{key}": value for key, value in rates.items()}, step=row.frames)
    run.plan_next_eval(row.frames)
    if run.bar is not None:
        run.bar.write(f"eval at {row.frames} frames ({row.wall_s:.0f} s): hit clean "
                      f"{100 * row.clean_hit:.1f} % disturbed {100 * row.disturbed_hit:.1f} %")
    stop_at = run.cfg.trainer.stop_at_hit
    if stop_at is not None and row.disturbed_hit >= stop_at:
        run.stopped = "stop_at_hit"
    elif run.on_eval is not None and run.on_eval(row):
        run.stopped = "on_eval"


def _evaluate_if_due(p: Pipeline, run: _Run, learning_ends: bool) -> None:
    if p.validation is None or run.stage != LEARNING:
        return
    last = run.evals.rows[-1].frames if run.evals.rows else -1
    if p.learner.frames_seen >= run.next_eval or (learning_ends and last != p.learner.frames_seen):
        _evaluate(p, run)


def _frame_budget_spent(p: Pipeline, cfg: DictConfig) -> bool:
    """``trainer.max_frames``: the learning stage has collected its frames (it ends there, as
    after ``trainer.learning_episodes``, and the exploiting stage follows)."""
    budget = cfg.trainer.max_frames
    return budget is not None and p.learner.frames_seen >= budget


def _stop_at_wall_limit(p: Pipeline, run: _Run) -> None:
    """``trainer.max_wall_s``: end the run now, with a last evaluation of the policy."""
    limit = run.cfg.trainer.max_wall_s
    if run.stopped is None and limit is not None and run.wall >= limit:
        _evaluate_if_due(p, run, learning_ends=True)
        run.stopped = "max_wall_s"


def _switch_to_exploiting(p: Pipeline, cfg: DictConfig, live: bool = False) -> None:
    """Stop learning and exploring; switch the motion disturbances of Section 4.1 on; a run
    that learnt in randomised worlds exploits in the fixed world they widen, and at the
    ``live`` switch (not when a checkpoint is restored) drops the episodes in flight, which
    began in the randomised worlds.

    The attack needs no switch for its own episodes (it ends with the last learning episode,
    ``attack_until``); disabling it also stops it for episodes still running at ``B > 1``.
    """
    t = cfg.trainer
    p.base.set_disturbance(t.exploit_sigma_xdot, t.exploit_sigma_ydot, t.exploit_sigma_psidot_deg)
    p.collector.exploration_type = ExplorationType.DETERMINISTIC
    if p.base.config.randomised:
        p.base.fix_deployments()
        if live:
            p.collector.reset()
    if p.attack is not None:
        p.attack.disable()


def _checkpoint_if_due(p: Pipeline, run: _Run, finished: list) -> bool:
    """Checkpoint every ``checkpoint_every`` episodes, at the end and on a signal.

    Returns whether the run stops now.
    """
    episodes = run.episodes.episodes
    stops = run.stop.received is not None or run.stopped is not None
    if not finished:
        # mid-episode: a signal, a stop rule or a protocol already done stops (a frame budget
        # can end the learning stage mid-episode with no exploiting episodes to fly); the
        # checkpoint holds the state
        stops = stops or episodes >= run.stop_at
        if stops:
            _write_checkpoint(run, p)
        return stops
    if episodes >= run.next_ckpt or episodes >= run.stop_at or stops:
        _write_checkpoint(run, p)
        run.plan_next_checkpoint()
    return episodes >= run.stop_at or stops


def _write_checkpoint(run: _Run, p: Pipeline) -> None:
    """``checkpoints/last.pt`` (the former one kept as ``prev.pt``) and ``metrics.csv`` with it."""
    writing = time.perf_counter()
    extra = {"wall_clock_s": run.wall, "evals": run.evals.state_dict(),
             "checkpoint_s": run.checkpoint_s, "logger": run.logger.state_dict()}
    state = checkpoint_state(p, run.episodes, run.stage, extra)
    save_checkpoint(run.run_dir / "checkpoints", state)
    p.replay_files.commit(state["buffer"])  # segments no kept checkpoint names are deleted
    run.episodes.write_csv(run.run_dir / "metrics.csv")
    run.checkpoint_s += time.perf_counter() - writing


# ---- finish -----------------------------------------------------------------------------------
def _finish(p: Pipeline, run: _Run) -> RunResult:
    """The outputs (``metrics.csv``, figures, exported policy and critic, ``summary.json``)."""
    episodes = run.episodes
    del episodes.records[run.total:]
    interrupted = None if run.stop.received is None else run.stop.received.name
    if run.stopped is not None:
        log.warning("%s: stopped by trainer.%s after %d episodes, %d frames, %.0f s (best "
                    "validation row: %s)", run.run_dir, run.stopped, episodes.episodes,
                    p.learner.frames_seen, run.wall, run.evals.best)
    summary = write_outputs(run.run_dir, run.cfg, p, episodes, run.wall,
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
