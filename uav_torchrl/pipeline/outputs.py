"""What a finished (or stopped) run leaves in its directory: ``metrics.csv``, the learning curves,
``policy.pt`` and ``critic.pt``, ``eval_curve.png`` and ``summary.json`` with the stage rates."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from omegaconf import DictConfig

from uav_torchrl.pipeline.agent import critic_atoms
from uav_torchrl.pipeline.episodes import EpisodeLog
from uav_torchrl.pipeline.evaluator import EvalLog
from uav_torchrl.pipeline.export import CRITIC_FILE, export_critic, export_policy
from uav_torchrl.pipeline.factories import Pipeline
from uav_torchrl.pipeline.figures import plot_eval_curve, plot_learning_curves
from uav_torchrl.pipeline.safe_files import atomic_write_text

__all__ = ["LEARNING", "EXPLOITING", "write_outputs", "export_run_policy", "stage_rates"]

#: The protocol's two stages, as ``metrics.csv`` and ``summary.json`` name them.
LEARNING, EXPLOITING = "learning", "exploiting"


def write_outputs(run_dir: Path, cfg: DictConfig, p: Pipeline, episodes: EpisodeLog,
                  wall: float, completed: bool, interrupted: str | None = None,
                  stopped: str | None = None, evals: EvalLog | None = None,
                  checkpoint_s: float = 0.0) -> dict:
    """Write the run's outputs; return the summary written to ``summary.json``."""
    episodes.write_csv(run_dir / "metrics.csv")
    recs = episodes.records
    mine = [r for r in recs if episodes.learner_flew(r)]  # a teacher's episodes left out
    plot_learning_curves(
        {cfg.experiment_name: {"outcome": [r.outcome for r in mine], "ret": [r.ret for r in mine]}},
        run_dir / "learning_curves.png", window=cfg.trainer.rate_window,
        stage_boundary=cfg.trainer.learning_episodes if cfg.trainer.exploiting_episodes else None,
    )
    export_run_policy(run_dir / "policy.pt", p, cfg)
    # the attacked evaluation's Q' without the checkpoint (which holds the replay buffer)
    export_critic(run_dir / CRITIC_FILE, p.agent.loss, algorithm=cfg.algo.name,
                  network=cfg.network, world=cfg.env.world, atoms=critic_atoms(cfg.algo))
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
        "learning": stage_rates(recs, LEARNING, cfg.trainer.rate_window, episodes.teacher_worlds),
        "exploiting": stage_rates(recs, EXPLOITING, cfg.trainer.rate_window),
    }
    if episodes.teacher_worlds:  # how the planner teacher flew its learning worlds
        summary["teacher"] = stage_rates([r for r in recs if not episodes.learner_flew(r)],
                                         LEARNING, len(recs) or 1)
    if evals is not None and evals.rows:
        summary["validation"] = {"worlds": cfg.trainer.eval_worlds, "seed": cfg.trainer.eval_seed,
                                 "evaluations": len(evals.rows), "seconds": evals.seconds,
                                 "last": asdict(evals.rows[-1]), "best": asdict(evals.best)}
        plot_eval_curve(evals.rows, run_dir / "eval_curve.png",
                        title=f"{cfg.experiment_name}, seed {cfg.seed}: validation worlds "
                              f"({cfg.trainer.eval_worlds})")
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


def export_run_policy(path: Path, p: Pipeline, cfg: DictConfig) -> None:
    """The pipeline's actor as a policy file (``policy.pt``, ``best.pt``, snapshots)."""
    export_policy(path, p.agent.actor, algorithm=cfg.algo.name, network=cfg.network,
                  world=cfg.env.world)


def stage_rates(records: list, stage: str, window: int, teacher_worlds: int = 0) -> dict[str, float]:
    """Hit / crash / lost rates and mean return of a stage (the learning stage's last ``window``),
    over the episodes the learner flew (not those of a teacher's worlds ``[0, teacher_worlds)``)."""
    rows = [r for r in records if r.stage == stage and (stage != LEARNING or r.world >= teacher_worlds)]
    if stage == LEARNING:
        rows = rows[-window:]
    n = len(rows)
    out = {k: (sum(r.outcome == k for r in rows) / n if n else float("nan"))
           for k in ("hit", "crash", "lost")}
    out["episodes"] = n
    out["mean_return"] = sum(r.ret for r in rows) / n if n else float("nan")
    return out
