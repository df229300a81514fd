"""DAgger from the planner: a policy that observes what our learners observe, taught by
:class:`~uav_torchrl.planners.MPPIPlanner`, which knows the world, or by
:class:`~uav_torchrl.planners.SensedPlanner`, which knows only what the UAV's sensor has seen
(``knowledge``: a teacher whose choices the student's observation can explain).

Round 0 flies the teacher on ``worlds`` fresh worlds and records, at every step of every
running world, the observation the env gives a policy and the teacher's action. Each later
round flies the student (with probability ``beta_r = beta ** r`` per world and step the
teacher's action is executed instead) and the teacher labels every state the student visits
(Ross et al. 2011). After every round the student is refitted on all labels so far (mean
squared error of the action in its bounds) and flown on validation worlds, clean, disturbed
and at threat density 0.5; ``dagger.csv`` holds those rows and ``policy.pt`` the student of
the last round (``round<r>.pt`` each round's), in the policy format every tool of the package
flies.

The worlds: by default the randomised, disturbed learning world of the robust recipe
(density ~ U(0.1, 0.5), moving share ~ U(0, 1), σ 10 / 10 m/s, 5°/s); the teacher's margin is
sized by those disturbances. Validation worlds are deployed from ``val_seed`` (200000 on), as
the training pipeline's are; the report's worlds are never flown.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from uav_torchrl.envs import Outcome, UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.export import export_policy
from uav_torchrl.pipeline.flights import HEADLINE_CONDITIONS, fly_policy
from uav_torchrl.pipeline.models import deterministic_actor
from uav_torchrl.pipeline.schema import NetworkConf
from uav_torchrl.planners import PlannerConfig, make_planner

__all__ = ["DaggerConfig", "collect", "fit", "dagger", "VALIDATION"]

#: Validation conditions of every round: name -> (disturbance sigmas, world overrides).
VALIDATION = HEADLINE_CONDITIONS


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger's settings."""

    #: DAgger rounds after the teacher's own (0: behaviour cloning only)
    rounds: int = 4
    #: fresh worlds flown per round (one batch)
    worlds: int = 256
    #: steps flown per world and round at most (an episode cut there is simply not continued)
    max_steps: int = 400
    #: probability of executing the teacher's action in round r is beta ** r
    beta: float = 0.5
    #: gradient steps of the refit after each round
    fit_steps: int = 3000
    #: mini-batch of the refit
    batch_size: int = 1024
    #: Adam learning rate of the refit
    lr: float = 1e-3
    #: hidden layers of the student
    hidden: tuple[int, ...] = (256, 256)
    #: validation worlds per condition after each round (seeds val_seed + i)
    val_worlds: int = 200
    #: first validation world seed
    val_seed: int = 200_000
    #: seeds the student's initialisation, the worlds flown and the mixing draws
    seed: int = 0

    def __post_init__(self) -> None:
        for key, low in (("rounds", 0), ("worlds", 1), ("max_steps", 1), ("fit_steps", 1),
                         ("batch_size", 1), ("val_worlds", 1)):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"dagger.{key}={v!r}: expected an integer >= {low}")
        if not (0.0 <= self.beta <= 1.0):
            raise ValueError(f"dagger.beta={self.beta!r}: expected a probability in [0, 1]")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"dagger.lr={self.lr!r}: expected a finite number > 0")


def collect(env: UAVWorldEnv, teacher, student, beta: float,
            generator: torch.Generator, max_steps: int) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Fly one episode per world of ``env``; return (observations [N, O], teacher actions
    [N, 2], outcome counts) over every step of every running world.

    The executed action is the teacher's where a ``beta`` draw says so (every step with
    ``student=None``), the student's elsewhere; the label is always the teacher's.
    """
    teacher.reset()
    obs, labels = [], []
    td = env.reset()
    b = env.num_worlds
    running = torch.ones(b, dtype=torch.bool)
    outcome = torch.zeros(b, dtype=torch.int64)
    with torch.no_grad():
        for _ in range(max_steps):
            label = teacher.act({k: v for k, v in td["state"].items()})
            obs.append(td["observation"][running])
            labels.append(label[running])
            action = label
            if student is not None:
                mine = student(td.select("observation"))["action"]
                use_teacher = torch.rand(b, generator=generator) < beta
                action = torch.where(use_teacher.unsqueeze(-1), label, mine)
            td = env.step(td.set("action", action))
            nxt = td["next"]
            ended = running & nxt["done"].squeeze(-1)
            outcome = torch.where(ended, nxt["outcome"].squeeze(-1), outcome)
            running &= ~ended
            if not bool(running.any()):
                break
            td = step_mdp(td)
    counts = {k: int((outcome == int(v)).sum()) for k, v in
              (("hit", Outcome.HIT), ("crash", Outcome.CRASH), ("lost", Outcome.LOST))}
    counts["cut"] = int(running.sum())
    return torch.cat(obs), torch.cat(labels), counts


def fit(student, obs: torch.Tensor, labels: torch.Tensor, cfg: DaggerConfig,
        generator: torch.Generator) -> float:
    """Refit ``student`` on all labels (MSE of the action); return the last loss."""
    opt = torch.optim.Adam(student.parameters(), lr=cfg.lr)
    n = obs.shape[0]
    loss = torch.zeros(())
    for _ in range(cfg.fit_steps):
        idx = torch.randint(n, (min(cfg.batch_size, n),), generator=generator)
        pred = student(TensorDict({"observation": obs[idx]}, batch_size=[idx.numel()]))["action"]
        loss = torch.nn.functional.mse_loss(pred, labels[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def _validate(student, world: UAVWorldConfig, cfg: DaggerConfig) -> dict[str, float]:
    fixed = dataclasses.replace(world.without_randomisation(), compile_step=False)
    out = {}
    for name, (sigma, overrides) in VALIDATION.items():
        res = fly_policy(student, dataclasses.replace(fixed, **overrides),
                         num_worlds=cfg.val_worlds, seed=cfg.val_seed, disturbance=sigma)
        out[f"{name}_hit"] = res.rate("hit")
    return out


def dagger(out: Path, world: UAVWorldConfig, planner: PlannerConfig | dict | None = None,
           cfg: DaggerConfig = DaggerConfig(), *, knowledge: str = "world",
           progress=print) -> list[dict]:
    """Run DAgger (see the module docstring) with a teacher that knows ``knowledge``
    (:data:`~uav_torchrl.planners.KNOWLEDGE`); write ``out/`` and return the rows of
    ``dagger.csv``."""
    out.mkdir(parents=True, exist_ok=True)
    world = dataclasses.replace(world, max_steps=max(world.max_steps, cfg.max_steps),
                                check_actions=False, compile_step=False)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    network = NetworkConf(hidden=list(cfg.hidden))
    env = UAVWorldEnv(world, batch_size=cfg.worlds, seed=cfg.seed)
    student = deterministic_actor(world.observation_size, env.action_spec_unbatched, network)
    teacher = make_planner(world, planner, knowledge)
    data_obs, data_act, rows = [], [], []
    for r in range(cfg.rounds + 1):
        env.set_seed(cfg.seed * 1000 + r)  # fresh worlds every round
        beta = cfg.beta ** r
        obs, act, counts = collect(env, teacher, None if r == 0 else student.eval(), beta, gen,
                                   cfg.max_steps)
        data_obs.append(obs)
        data_act.append(act)
        student.train()
        loss = fit(student, torch.cat(data_obs), torch.cat(data_act), cfg, gen)
        student.eval()
        row = {"round": r, "beta": beta, "labels": sum(o.shape[0] for o in data_obs),
               "flown_hit": counts["hit"] / cfg.worlds, "loss": loss, **_validate(student, world, cfg)}
        rows.append(row)
        export_policy(out / f"round{r}.pt", student, algorithm="ddpg", network=network, world=world)
        _write_csv(out / "dagger.csv", rows)
        progress(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                           for k, v in row.items()))
    export_policy(out / "policy.pt", student, algorithm="ddpg", network=network, world=world)
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)
