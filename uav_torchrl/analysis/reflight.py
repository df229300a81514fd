"""Re-flown evaluation: an exported policy on fresh worlds, clean and disturbed.

``python -m uav_torchrl.analysis.reflight RUN_DIR_OR_POLICY... [--worlds N] [--seed S]``
re-flies each policy with :func:`~uav_torchrl.pipeline.flights.fly_policy` on ``N`` fresh
worlds, clean and with the exploiting disturbances
(:data:`~uav_torchrl.pipeline.flights.EXPLOITING_DISTURBANCE`), and writes ``reflight.json``
beside it (the file the protocol and ablation tables read).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from uav_torchrl.pipeline.export import load_policy
from uav_torchrl.pipeline.flights import EXPLOITING_DISTURBANCE, fly_policy

__all__ = ["reflight", "main"]


def reflight(policy_path, *, num_worlds: int, seed: int, device: str = "cpu") -> dict:
    """Re-fly an exported ``policy.pt`` on fresh worlds, clean and with the exploiting
    disturbances; return ``{"clean": rates, "disturbed": rates, "worlds": N, "seed": s}``."""
    actor, world = load_policy(policy_path, device=device)
    out: dict = {"policy": str(policy_path), "worlds": num_worlds, "seed": seed}
    for name, dist in (("clean", (0.0, 0.0, 0.0)), ("disturbed", EXPLOITING_DISTURBANCE)):
        res = fly_policy(actor, world, num_worlds=num_worlds, seed=seed, disturbance=dist,
                         device=device)
        out[name] = {**res.rates(), "mean_length": float(res.length.float().mean())}
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    """``python -m uav_torchrl.analysis.reflight RUN_DIR_OR_POLICY... [--worlds N] [--seed S]``

    Re-flies each policy (a ``policy.pt`` or a run directory holding one) on ``N`` fresh
    worlds, clean and disturbed, prints the rates and writes ``reflight.json`` beside a
    ``policy.pt`` (``<name>.reflight.json`` beside any other ``<name>.pt``).
    """
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--worlds", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=10_000,
                    help="world seed; keep it away from training seeds (default 10000)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = []
    for p in map(Path, args.paths):
        policy = p / "policy.pt" if p.is_dir() else p
        if not policy.exists():
            raise FileNotFoundError(f"{policy}: no exported policy there")
        res = reflight(policy, num_worlds=args.worlds, seed=args.seed)
        out = policy.parent / ("reflight.json" if policy.name == "policy.pt"
                               else f"{policy.stem}.reflight.json")
        out.write_text(json.dumps(res, indent=2))
        c, d = res["clean"], res["disturbed"]
        print(f"{policy}: clean hit {100 * c['hit']:.1f}% crash {100 * c['crash']:.1f}% "
              f"lost {100 * c['lost']:.1f}% | disturbed hit {100 * d['hit']:.1f}% "
              f"crash {100 * d['crash']:.1f}% lost {100 * d['lost']:.1f}% ({args.worlds} worlds)")
        results.append(res)
    return results


if __name__ == "__main__":
    main()
