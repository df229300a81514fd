"""``evaluate(cfg)``: Experiments I-III, Table 3 and the attacked evaluation of a policy set.

The pure function behind ``python -m uav_torchrl.evaluate`` (``conf/evaluate.yaml``). It finds
the agents (every seed of every experiment whose policy file exists, and the hand-written
controller), flies every unit of :mod:`uav_torchrl.evaluate.work_units` (cached), reads the
training runs' metrics for Table 1, then writes ``results.json``, ``details.json``, the figures
and ``REPORT.md`` into ``out_dir`` (:mod:`uav_torchrl.evaluate.report`).

A finished evaluation is a no-op: its key (the resolved config and every policy and
critic file digest) is stored in ``out_dir/evaluation.json``; a re-run with the same key
returns at once unless ``force=true``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from uav_torchrl.evaluate.agents import (
    HEURISTIC,
    PLANNER,
    EvalAgent,
    discover_agents,
    file_digest,
    heuristic_agent,
    planner_agent,
)
from uav_torchrl.evaluate.learning_world import run_disturbances, run_learning_world
from uav_torchrl.evaluate.report import write_report
from uav_torchrl.evaluate.work_units import Unit, fixed_scenario, run_unit
from uav_torchrl.evaluate.world import EvalConfigError, eval_world
from uav_torchrl.pipeline.episodes import read_metrics_csv

__all__ = ["evaluate", "EvaluationResult", "PARTS", "SWEEPS"]

log = logging.getLogger(__name__)

PARTS = ("table1", "table2", "sweeps", "attacked")
SWEEPS = ("density", "moving", "noise")


@dataclass
class EvaluationResult:
    out_dir: Path
    results: dict | None
    skipped: bool  #: True when the finished evaluation was found and nothing was flown


class MissingExtraError(ImportError):
    """The statistics libraries of the ``eval`` extra are not installed."""


def _check_extra() -> None:
    import importlib.util

    missing = [m for m in ("rliable", "scikit_posthocs", "pingouin", "pandas")
               if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtraError(f"the evaluation's statistics need {missing}: "
                                "pip install -e '.[eval]'")


def _check(cfg: DictConfig) -> None:
    eval_world(cfg)
    for part in cfg.parts:
        if part not in PARTS:
            raise EvalConfigError(f"parts: {part!r} is not one of {PARTS}")
    for name in cfg.sweeps.points:
        if name not in SWEEPS:
            raise EvalConfigError(f"sweeps.points: {name!r} is not one of {SWEEPS}")
    for key in ("table1.worlds", "sweeps.worlds", "attacked.worlds"):
        v = OmegaConf.select(cfg, key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise EvalConfigError(f"{key}={v!r}: expected an integer >= 1")
    for s in cfg.attacked.sigmas:
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
            raise EvalConfigError(f"attacked.sigmas: {s!r} is not a number > 0")
    if cfg.only is not None and not set(_as_list(cfg.only)) <= set(cfg.experiments) | {HEURISTIC,
                                                                                        PLANNER}:
        raise EvalConfigError(f"only={cfg.only!r}: expected names among "
                              f"{sorted(cfg.experiments) + [HEURISTIC, PLANNER]}")
    if cfg.get("planner") is not None:
        from uav_torchrl.planners import PlannerConfigError

        try:
            planner_agent(_planner_settings(cfg))
        except PlannerConfigError as err:
            raise EvalConfigError(str(err).splitlines()[0]) from None


def _planner_settings(cfg: DictConfig) -> dict:
    """``cfg.planner`` as :class:`~uav_torchrl.planners.PlannerConfig` fields."""
    settings = OmegaConf.to_container(cfg.planner, resolve=True)
    if not isinstance(settings, dict):
        raise EvalConfigError(f"planner={settings!r}: expected a mapping of planner settings "
                              "or null")
    return settings


def _as_list(v) -> list:
    return list(v) if isinstance(v, (list, tuple)) or OmegaConf.is_list(v) else [v]


def _world_fields(cfg: DictConfig, extra: dict | None = None) -> dict:
    base = dataclasses.asdict(eval_world(cfg))
    base.update(extra or {})
    base["check_actions"] = False
    base["compile_step"] = bool(cfg.compile_step)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in base.items()}


def _units(cfg: DictConfig) -> list[Unit]:
    """Every unit of the configured parts, in a fixed order."""
    units: list[Unit] = []
    common = dict(world_seed=int(cfg.world_seed), noise_seed=int(cfg.noise_seed))
    if "table1" in cfg.parts:
        t = cfg.table1
        units.append(Unit("fresh", "exploiting", _world_fields(cfg), worlds=t.worlds,
                          disturbance=tuple(t.disturbance), **common))
        units.append(Unit("fresh", "clean", _world_fields(cfg), worlds=t.worlds,
                          disturbance=(0.0, 0.0, 0.0), **common))
    if "table2" in cfg.parts:
        t = cfg.table2
        wf = _world_fields(cfg)
        sc = fixed_scenario(eval_world(cfg), start=list(t.start), target=list(t.target),
                            num_threats=t.num_threats, moving_fraction=t.moving_fraction,
                            layout_seed=t.layout_seed)
        units.append(Unit("scenario", "fixed", wf, worlds=1, disturbance=tuple(t.disturbance),
                          scenario=dataclasses.asdict(sc), snapshots_s=tuple(t.snapshots_s),
                          **common))
    if "sweeps" in cfg.parts:
        s = cfg.sweeps
        for name in s.points:
            spec = s[name]
            for v in spec["values"]:
                extra = (OmegaConf.to_container(spec.world, resolve=True)
                         if spec.get("world") is not None else {})
                dist = tuple(s.disturbance)
                if name == "noise":
                    dist = (float(v), float(v), dist[2])
                else:
                    extra[spec.key] = float(v)
                units.append(Unit("sweep", f"{name}={v:g}", _world_fields(cfg, extra),
                                  worlds=s.worlds, disturbance=dist, **common))
    if "attacked" in cfg.parts:
        a = cfg.attacked
        for sigma in a.sigmas:
            units.append(Unit("attacked", f"sigma={sigma:g}", _world_fields(cfg),
                              worlds=a.worlds, disturbance=tuple(a.disturbance),
                              attack={"sigma": float(sigma), "num_candidates": a.num_candidates},
                              **common))
    return units


def _critic_agent(agent: EvalAgent, agents: list[EvalAgent], cfg: DictConfig) -> EvalAgent | None:
    """Whose critic attacks ``agent``: its own run's; the controller, which has none, is
    attacked with the critic of ``attacked.heuristic_critic`` (its lowest seed with a
    critic file or checkpoint)."""
    if agent.name != HEURISTIC:
        return agent
    donors = [a for a in agents if a.name == cfg.attacked.heuristic_critic and a.critic_path]
    return min(donors, key=lambda a: a.seed) if donors else None


def _evaluation_key(cfg: DictConfig, agents: list[EvalAgent]) -> str:
    files = []
    for a in agents:
        critic = a.critic_path
        files.append([a.name, a.seed, a.digest, file_digest(critic) if critic else None,
                      *(file_digest(a.run_dir / f) if a.run_dir and (a.run_dir / f).is_file()
                        else None for f in ("metrics.csv", "config.yaml"))])
    conf = OmegaConf.to_container(cfg, resolve=True)
    for k in ("force", "threads", "report"):
        conf.pop(k, None)
    blob = json.dumps({"config": conf, "files": files}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def read_training_metrics(run_dir: Path, window: int) -> dict[str, dict[str, float]] | None:
    """Table 1 rates of one run from its ``metrics.csv``: the last ``window`` learning episodes
    and every exploiting episode (``None`` without the file; a stage with no episode is NaN),
    and the disturbances it learnt and exploited in (``learning_sigma``, ``exploit_sigma``,
    from its ``config.yaml``) with the per-world ranges of a randomised learning world
    (``learning_ranges``: key -> ``[low, high]``, empty for a fixed world)."""
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return None
    stages: dict[str, list[str]] = defaultdict(list)
    curve: dict[str, list] = {"outcome": [], "ret": []}
    for row in read_metrics_csv(path):
        stages[row.stage].append(row.outcome)
        curve["outcome"].append(row.outcome)
        curve["ret"].append(row.ret)
    out: dict[str, Any] = {}
    for stage, rows in (("learning", stages["learning"][-window:]),
                        ("exploiting", stages["exploiting"])):
        n = len(rows)
        out[stage] = {k: (sum(r == k for r in rows) / n if n else math.nan)
                      for k in ("hit", "crash", "lost")} | {"episodes": n}
    out["curve"] = curve
    out["learning_episodes"] = len(stages["learning"])
    out["learning_sigma"], out["exploit_sigma"] = run_disturbances(run_dir / "config.yaml")
    out["learning_ranges"] = {k: list(v) for k, v in run_learning_world(run_dir / "config.yaml").ranges}
    return out


def evaluate(cfg: DictConfig, overrides: list[str] = ()) -> EvaluationResult:
    """Run the configured evaluation; see the module docstring and ``conf/evaluate.yaml``.

    ``overrides``: the command line's overrides, quoted in REPORT.md as the command that
    regenerates it.
    """
    _check(cfg)
    if cfg.report:
        _check_extra()
    torch.set_num_threads(int(cfg.threads))
    out_dir = Path(cfg.out_dir)
    experiments = {str(k): str(v) for k, v in cfg.experiments.items()}
    agents = discover_agents(experiments, cfg.policies, cfg.runs)
    if cfg.heuristic:
        agents.append(heuristic_agent())
    if cfg.get("planner") is not None:
        agents.append(planner_agent(_planner_settings(cfg)))
    if cfg.only is not None:
        keep = set(_as_list(cfg.only))
        agents = [a for a in agents if a.name in keep]
    if not agents:
        raise FileNotFoundError(f"no policy matches {cfg.policies} for {sorted(experiments)} "
                                "and the controller is off (heuristic=false)")
    key = _evaluation_key(cfg, agents)
    stamp = out_dir / "evaluation.json"
    if cfg.report and not cfg.force and stamp.is_file() and (out_dir / "results.json").is_file():
        if json.loads(stamp.read_text()).get("key") == key:
            print(f"{out_dir}: this evaluation is finished (same config and files); "
                  "force=true runs it again")
            return EvaluationResult(out_dir, json.loads((out_dir / "results.json").read_text()), True)

    units = _units(cfg)
    flights: dict[str, dict[str, dict[int, dict]]] = defaultdict(lambda: defaultdict(dict))
    # the planner reads the true state, not the observation: the attack cannot reach it
    work = [(a, u) for a in agents for u in units if not (u.attack and a.planner is not None)]
    bar = tqdm(total=len(work), desc="evaluate", unit="flight", dynamic_ncols=True)
    for agent, unit in work:
        bar.set_postfix_str(f"{agent.name} s{agent.seed} {unit.kind} {unit.point}")
        critic_agent = _critic_agent(agent, agents, cfg) if unit.attack else None
        res = run_unit(unit, agent, Path(cfg.cache_dir), force=bool(cfg.force),
                       critic_agent=critic_agent)
        if res is None:
            log.warning("%s seed %d: no critic (critic.pt or checkpoints/last.pt) in %s; "
                        "its attacked rows are absent",
                        agent.name, agent.seed,
                        (critic_agent.run_dir if critic_agent else None) or "no run directory")
        else:
            flights[f"{unit.kind}:{unit.point}"][agent.name][agent.seed] = res
        bar.update()
    bar.close()
    if not cfg.report:
        print(f"flights cached in {cfg.cache_dir}; a run with report=true gathers them")
        return EvaluationResult(out_dir, None, False)

    training = {}
    for a in agents:
        if a.run_dir is not None:
            m = read_training_metrics(a.run_dir, int(cfg.table1.learning_window))
            if m is not None:
                training.setdefault(a.name, {})[a.seed] = m
            else:
                log.warning("%s seed %d: no metrics.csv in %s; Table 1's training rows are absent",
                            a.name, a.seed, a.run_dir)
    results = write_report(cfg, out_dir, agents, flights, training, list(overrides))
    stamp.write_text(json.dumps({"key": key, "commit": results["commit"]}, indent=2))
    return EvaluationResult(out_dir, results, False)
