"""stable-baselines3's SAC, with its own defaults, on our gymnasium id: the outside yardstick.

A learner of ours should learn at least as fast as SB3's SAC with its defaults on the same
world. This module trains ``stable_baselines3.SAC("MlpPolicy", env, seed=seed)`` -- every
hyper-parameter left at SB3's default -- on ``gymnasium.make("uav_torchrl/UAVWorld-v0",
**world)`` and writes what a run of ours writes, so the two compare with the same tools:

- ``metrics.csv``: one row per finished episode in the pipeline's columns (stage
  ``learning``; ``epsilon`` empty);
- ``summary.json``: SB3's version and hyper-parameters, the episodes needed to reach a
  rolling hit rate (:func:`~uav_torchrl.analysis.ablation.episodes_to_reach`), and the final
  deterministic policy re-flown on fresh worlds, clean and disturbed, with
  :func:`~uav_torchrl.pipeline.flights.fly_policy` (the worlds our policies are re-flown on);
- ``policy.pt``: SB3's deterministic actor (``tanh(mu(s))`` scaled to the action bounds) in our
  policy format (:func:`export_sb3_actor`), so the evaluation harness, the re-flight and the
  demo fly it as they fly ours (agent ``sb3_sac`` of ``conf/evaluate.yaml``).

``python -m uav_torchrl.analysis.sb3_reference --out DIR --steps 100000 --seed 0
[--observation-encoding relative]``; needs the optional extra ``pip install -e '.[sb3]'``.
``python -m uav_torchrl.analysis.sb3_reference --compare SB3_DIR OUR_RUN_DIR`` prints the
side-by-side table (episodes to 50 / 70 / 90 % rolling hit, re-flown rates).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from uav_torchrl.analysis.ablation import episodes_to_reach, read_outcomes
from uav_torchrl.envs import UAVWorldConfig
from uav_torchrl.pipeline.episodes import CSV_FIELDS
from uav_torchrl.pipeline.flights import EXPLOITING_DISTURBANCE, fly_policy
from uav_torchrl.pipeline.schema import NetworkConf

#: The pipeline's ``metrics.csv`` columns (SB3 rows leave ``epsilon`` empty).
COLUMNS = tuple(CSV_FIELDS)
#: Rolling-hit thresholds of the comparison, and its window (episodes).
THRESHOLDS, WINDOW = (0.5, 0.7, 0.9), 100


def _sb3():
    try:
        import stable_baselines3
    except ImportError as err:  # an optional extra, not a dependency of the package
        raise SystemExit("stable-baselines3 is not installed: pip install -e '.[sb3]'") from err
    return stable_baselines3


class SB3Policy:
    """``td -> td`` view of an SB3 model: writes its deterministic ``"action"`` ``[B, 2]``."""

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"].detach().cpu().numpy()
        action, _ = self.model.predict(obs, deterministic=True)
        return td.set("action", torch.as_tensor(np.asarray(action, dtype=np.float32),
                                                device=td.device).reshape(*td.batch_size, -1))


def _episode_logger(path: Path, total_steps: int, progress: bool):
    """An SB3 callback writing one ``metrics.csv`` row per finished episode."""
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm.auto import tqdm

    class EpisodeCSV(BaseCallback):
        def _on_training_start(self) -> None:
            self.fh = path.open("w", newline="")
            self.writer = csv.writer(self.fh)
            self.writer.writerow(COLUMNS)
            self.episodes, self.ret, self.length, self.hits = 0, 0.0, 0, []
            self.bar = tqdm(total=total_steps, desc="sb3 sac", unit="step", disable=not progress)

        def _on_step(self) -> bool:
            self.ret += float(self.locals["rewards"][0])
            self.length += 1
            self.bar.update(1)
            if bool(self.locals["dones"][0]):
                info: dict[str, Any] = self.locals["infos"][0]
                self.episodes += 1
                self.writer.writerow([self.episodes, "learning", info["outcome"].lower(),
                                      self.ret, self.length, info["path_length"],
                                      info["flight_time"], "", 0])
                self.hits.append(info["outcome"].lower() == "hit")
                self.bar.set_postfix(episodes=self.episodes,
                                     hit100=f"{np.mean(self.hits[-WINDOW:]):.2f}")
                self.ret, self.length = 0.0, 0
            return True

        def _on_training_end(self) -> None:
            self.bar.close()
            self.fh.close()

    return EpisodeCSV()


def export_sb3_actor(model, path: Path, world: UAVWorldConfig) -> Path:
    """Write an SB3 SAC model's deterministic actor as a uav_torchrl ``policy.pt``.

    SB3's deterministic action is ``tanh(mu(latent_pi(s)))`` rescaled from [-1, 1] to the
    action bounds; ours (:func:`~uav_torchrl.pipeline.models.deterministic_actor`, exported as
    a ``ddpg``-family actor) is the same MLP followed by the same tanh and rescaling, so the
    weights copy over layer for layer. Only a ReLU ``MlpPolicy`` without gSDE fits; anything
    else is refused naming what differs.
    """
    from torch import nn

    from uav_torchrl.envs import UAVWorldEnv
    from uav_torchrl.pipeline.export import export_policy
    from uav_torchrl.pipeline.models import deterministic_actor

    actor = model.actor
    theirs = [m for m in actor.latent_pi if isinstance(m, nn.Linear)] + [actor.mu]
    acts = {type(m).__name__ for m in actor.latent_pi if not isinstance(m, nn.Linear)}
    if acts - {"ReLU"} or getattr(actor, "use_sde", False):
        raise ValueError(f"{type(model).__name__}: only a ReLU MlpPolicy without gSDE converts "
                         f"(activations {sorted(acts)}, use_sde={getattr(actor, 'use_sde', False)})")
    network = NetworkConf(hidden=[m.out_features for m in theirs[:-1]])
    spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched
    ours = deterministic_actor(world.observation_size, spec, network)
    linear = [m for m in ours.modules() if isinstance(m, nn.Linear)]
    if [tuple(m.weight.shape) for m in linear] != [tuple(m.weight.shape) for m in theirs]:
        raise ValueError(f"{type(model).__name__}: layers {[tuple(m.weight.shape) for m in theirs]} "
                         f"do not fit an actor of {world.observation_size} observations")
    with torch.no_grad():
        for mine, other in zip(linear, theirs):
            mine.weight.copy_(other.weight.detach().cpu())
            mine.bias.copy_(other.bias.detach().cpu())
    return export_policy(path, ours, algorithm="ddpg", network=network, world=world)


def train_sb3_sac(out: Path, *, steps: int, seed: int, world: dict[str, Any],
                  reflight_worlds: int = 500, reflight_seed: int = 10_000,
                  progress: bool = True) -> dict:
    """Train SB3's SAC with its defaults for ``steps`` env steps; write and return the summary."""
    sb3 = _sb3()
    import gymnasium as gym

    import uav_torchrl.envs.gym  # noqa: F401  (registers the id)

    if steps < 1:
        raise ValueError(f"steps={steps!r}: expected an integer >= 1")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    env = gym.make("uav_torchrl/UAVWorld-v0", **world)
    model = sb3.SAC("MlpPolicy", env, seed=seed, verbose=0)
    model.learn(total_timesteps=steps, callback=_episode_logger(out / "metrics.csv", steps, progress))
    config = env.unwrapped.config
    outcomes = read_outcomes(out / "metrics.csv")
    summary = {
        "library": f"stable-baselines3 {sb3.__version__}", "algorithm": "SAC", "seed": seed,
        "steps": steps, "episodes": len(outcomes), "world": world,
        "hyper_parameters": {k: _plain(getattr(model, k)) for k in (
            "learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma",
            "train_freq", "gradient_steps", "ent_coef", "target_update_interval")},
        "episodes_to_rolling_hit": {f"{t:.0%}": episodes_to_reach(outcomes, t, WINDOW)
                                    for t in THRESHOLDS},
        "rolling_window": WINDOW,
        "reflight": _reflight(SB3Policy(model), config, reflight_worlds, reflight_seed),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    # beside it, as our runs have it, so the ablation tables read both alike
    (out / "reflight.json").write_text(json.dumps(summary["reflight"], indent=2))
    export_sb3_actor(model, out / "policy.pt", config)
    return summary


def sb3_time_to_quality(validation, *, steps: int, eval_every: int, seed: int,
                        world: dict[str, Any], stop=None) -> list:
    """Train SB3's SAC with its defaults and fly its deterministic policy on ``validation``
    (:class:`~uav_torchrl.pipeline.evaluator.ValidationWorlds`) every ``eval_every`` env steps,
    as a run of ours does; return the rows (:class:`~uav_torchrl.pipeline.evaluator.EvalRow`,
    ``wall_s`` counted from building the model). ``stop(row) -> bool`` ends training early."""
    import time

    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    import uav_torchrl.envs.gym  # noqa: F401  (registers the id)
    from uav_torchrl.pipeline.evaluator import EvalRow

    sb3 = _sb3()
    if steps < 1 or eval_every < 1:
        raise ValueError(f"steps={steps!r}, eval_every={eval_every!r}: expected integers >= 1")
    torch.set_num_threads(1)
    start = time.perf_counter()
    env = gym.make("uav_torchrl/UAVWorld-v0", **world)
    model = sb3.SAC("MlpPolicy", env, seed=seed, verbose=0)
    rows: list = []

    class Evaluate(BaseCallback):
        episodes = 0

        def _on_step(self) -> bool:
            self.episodes += int(np.sum(self.locals["dones"]))
            if self.num_timesteps % eval_every and self.num_timesteps != steps:
                return True
            m = self.model  # SAC's defaults: gradient_steps updates every train_freq steps
            updates = (max(self.num_timesteps - m.learning_starts, 0) // m.train_freq.frequency
                       * m.gradient_steps)
            row = EvalRow(frames=self.num_timesteps, updates=updates, episodes=self.episodes,
                          wall_s=time.perf_counter() - start,
                          **validation.fly(SB3Policy(self.model)))
            rows.append(row)
            return not (stop is not None and stop(row))

    model.learn(total_timesteps=steps, callback=Evaluate())
    return rows


def _plain(v):
    if isinstance(v, (int, float, str, bool)) or v is None:
        return v
    return repr(v)


def _reflight(policy, world: UAVWorldConfig, worlds: int, seed: int) -> dict:
    res = {"worlds": worlds, "seed": seed}
    for name, dist in (("clean", None), ("disturbed", EXPLOITING_DISTURBANCE)):
        r = fly_policy(policy, world, num_worlds=worlds, seed=seed, disturbance=dist)
        res[name] = r.rates()
    return res


def compare(sb3_dir: Path, ours_dir: Path) -> str:
    """Markdown table: episodes to each rolling hit rate, and re-flown rates, side by side."""
    rows = []
    for label, d in (("stable-baselines3 SAC (its defaults)", sb3_dir), ("ours: sac", ours_dir)):
        outcomes = read_outcomes(d / "metrics.csv")
        reach = [episodes_to_reach(outcomes, t, WINDOW) for t in THRESHOLDS]
        fl = json.loads((d / "reflight.json").read_text()) if (d / "reflight.json").exists() else {}
        clean, dist = (fl.get(k, {}).get("hit", math.nan) for k in ("clean", "disturbed"))
        rows.append(f"| {label} | {len(outcomes)} | " + " | ".join(
            "never" if r is None else str(r) for r in reach)
            + f" | {100 * clean:.1f} / {100 * dist:.1f} |")
    head = ("| learner | episodes | " + " | ".join(
        f"episodes to {t:.0%} hit (rolling {WINDOW})" for t in THRESHOLDS)
        + " | re-flown clean / disturbed hit (%) |\n|---|---:|" + "---:|" * len(THRESHOLDS) + "---|")
    return "\n".join([head, *rows])


def main(argv: list[str] | None = None) -> dict | str:
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.analysis.sb3_reference",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="run directory to write")
    ap.add_argument("--steps", type=int, default=100_000, help="environment steps to train")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--observation-encoding", default=UAVWorldConfig.observation_encoding,
                    help="the world's observation (paper or relative); both learners must match")
    ap.add_argument("--reflight-worlds", type=int, default=500)
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("SB3_DIR", "OUR_RUN_DIR"))
    args = ap.parse_args(argv)
    if args.compare:
        text = compare(*args.compare)
        print(text)
        return text
    if args.out is None:
        ap.error("--out is required unless --compare is given")
    summary = train_sb3_sac(args.out, steps=args.steps, seed=args.seed,
                            world={"observation_encoding": args.observation_encoding},
                            reflight_worlds=args.reflight_worlds, progress=not args.no_progress)
    print(json.dumps({k: summary[k] for k in ("episodes", "episodes_to_rolling_hit", "reflight")},
                     indent=2))
    return summary


if __name__ == "__main__":
    main()
