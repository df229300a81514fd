"""``python -m uav_torchrl.imitation --out DIR [--rounds R] [--worlds N] [--world KEY=VALUE ...]
[--planner KEY=VALUE,...] [--knowledge world|memory|sensor]``: DAgger from the planner
(:mod:`uav_torchrl.imitation.dagger`)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import torch
import yaml

from uav_torchrl.envs import UAVWorldConfig
from uav_torchrl.imitation.dagger import DaggerConfig, dagger
from uav_torchrl.planners import KNOWLEDGE

#: The default world: the robust recipe's randomised, disturbed world, relative observation.
DEFAULT_WORLD = dict(observation_encoding="relative", threat_density_range=(0.1, 0.5),
                     moving_fraction_range=(0.0, 1.0), sigma_xdot=10.0, sigma_ydot=10.0,
                     sigma_psidot_deg=5.0)


def _pairs(items: list[str], what: str) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"{what} {item!r}: expected KEY=VALUE")
        out[key] = yaml.safe_load(value)
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.imitation", description=__doc__)
    ap.add_argument("--out", type=Path, required=True, help="directory of dagger.csv, policy.pt")
    fields = {f.name: f for f in dataclasses.fields(DaggerConfig)}
    for name, f in fields.items():
        if name != "hidden":
            ap.add_argument(f"--{name.replace('_', '-')}", type=type(f.default), default=f.default)
    ap.add_argument("--hidden", type=int, nargs="+", default=list(DaggerConfig.hidden))
    ap.add_argument("--world", nargs="*", default=[], metavar="KEY=VALUE",
                    help="UAVWorldConfig fields over the default randomised, disturbed world")
    ap.add_argument("--planner", nargs="*", default=[], metavar="KEY=VALUE",
                    help="PlannerConfig fields of the teacher")
    ap.add_argument("--knowledge", default="world", choices=list(KNOWLEDGE),
                    help="what the teacher knows of the threats: every one (world), what the "
                    "UAV's sensor has seen this episode (memory) or sees now (sensor)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    values = {n: getattr(args, n) for n in fields}
    values["hidden"] = tuple(args.hidden)
    try:
        cfg = DaggerConfig(**values)
        world = UAVWorldConfig.from_overrides(None, **{**DEFAULT_WORLD, **_pairs(args.world, "--world")})
    except (TypeError, ValueError) as err:
        raise SystemExit(str(err)) from None
    planner = _pairs(args.planner, "--planner")
    rows = dagger(args.out, world, planner, cfg, knowledge=args.knowledge)
    (args.out / "dagger.json").write_text(json.dumps(
        {"config": dataclasses.asdict(cfg), "world": dataclasses.asdict(world),
         "planner": planner, "knowledge": args.knowledge, "rows": rows}, indent=2))
    return rows


if __name__ == "__main__":
    main()
