"""What exploration noise costs a good controller: the ceiling it puts on learning-stage hits.

Table 1 of the paper counts hits over the last 500 *learning* episodes, which are flown with
exploration on. Whatever the actor has learnt, the executed action is ``clip(mu(s) + N_t)``,
so the noise alone bounds that figure. This module measures the bound: it flies the
hand-written reactive controller of :mod:`uav_torchrl.controllers` (≈ 94 % hit without noise) with
the training pipeline's own exploration module, built from config overrides exactly as a run
builds it, on the same fresh worlds for every setting.

Run::

    python -m uav_torchrl.analysis.exploration_cost --worlds 500 \\
        "exploration.ou_dt=1.0" "exploration.ou_dt=0.001"

Each positional argument is one setting: space-separated overrides of the training schema
(empty string: no exploration). Prints a markdown table of hit / crash / lost rates.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import ExplorationType

from uav_torchrl.config_dir import CONFIG_DIR
from uav_torchrl.controllers import heuristic_policy
from uav_torchrl.envs import UAVWorldEnv
from uav_torchrl.pipeline.agent import make_exploration
from uav_torchrl.pipeline.config import resolve_config, world_config
from uav_torchrl.pipeline.flights import fly_policy
from uav_torchrl.pipeline.schema import Algorithm

__all__ = ["exploration_cost", "main"]


def exploration_cost(overrides: list[str], *, num_worlds: int, seed: int,
                     experiment: str = "ddpg") -> dict[str, float]:
    """Hit / crash / lost rates of the reactive controller flown with the exploration module
    that ``+experiment=<experiment>`` plus ``overrides`` would train with (``[]``: the
    experiment's exploration; pass ``["algo.exploration_noise=none"]`` for none)."""
    from hydra import compose, initialize_config_dir


    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+experiment={experiment}", *overrides])
    cfg = resolve_config(cfg)
    world = world_config(cfg)
    env = UAVWorldEnv(world, batch_size=1, seed=0)
    controller = heuristic_policy(env)
    name = Algorithm(getattr(cfg.algo.name, "value", cfg.algo.name))
    torch.manual_seed(seed + 1)  # exploration modules draw from torch's global generator
    explore = make_exploration(cfg, name, env.action_spec_unbatched, device="cpu")
    policy = controller if explore is None else (lambda td: explore(controller(td)))
    res = fly_policy(policy, world, num_worlds=num_worlds, seed=seed,
                     exploration=ExplorationType.RANDOM)
    return {**res.rates(), "mean_length": float(res.length.float().mean())}


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("settings", nargs="+", help='e.g. "exploration.ou_dt=0.01" ("" = none)')
    ap.add_argument("--worlds", type=int, default=500)
    ap.add_argument("--seed", type=int, default=20_000)
    ap.add_argument("--experiment", default="ddpg")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    lines = [f"| setting ({args.experiment}) | hit (%) | crash (%) | lost (%) | mean length (steps) |",
             "|---|---:|---:|---:|---:|"]
    for setting in args.settings:
        overrides = setting.split() if setting.strip() else ["algo.exploration_noise=none"]
        r = exploration_cost(overrides, num_worlds=args.worlds, seed=args.seed,
                             experiment=args.experiment)
        lines.append(f"| {setting or 'no exploration'} | {100 * r['hit']:.1f} | "
                     f"{100 * r['crash']:.1f} | {100 * r['lost']:.1f} | {r['mean_length']:.0f} |")
        print(lines[-1], flush=True)
    md = "\n".join(lines) + "\n"
    print(md)
    return md


if __name__ == "__main__":
    main()
