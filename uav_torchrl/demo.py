"""Fly one demo episode with a hand-written controller and save pictures of it.

Run::

    python -m uav_torchrl.demo [--out outputs/demo] [--seed 0] [--policy {heuristic,random}]

or ``uav-demo`` with the same options (the console script of :func:`cli`).

writes ``frame.png`` (the world at the start, like the paper's Figure 6), ``trajectory.png``
(the flown path coloured by speed, like Figure 8) and ``episode.gif`` into ``--out`` and prints
the outcome, path length and flight time.

The controllers are :mod:`uav_torchrl.controllers` (the heuristic one needs no training).
"""

from __future__ import annotations

import argparse
import os
import sys

from uav_torchrl.controllers import heuristic_policy, random_policy
from uav_torchrl.envs import Outcome, UAVWorldEnv
from uav_torchrl.envs.recording import fly_episode, write_gif
from uav_torchrl.envs.render import plot_trajectory

__all__ = ["main", "cli"]


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description="Fly one UAV demo episode and save pictures.")
    ap.add_argument("--out", default="outputs/demo", help="output folder")
    ap.add_argument("--seed", type=int, default=0, help="world seed")
    ap.add_argument("--policy", choices=("heuristic", "random"), default="heuristic")
    ap.add_argument("--max-steps", type=int, default=None, help="default: the config's max_steps")
    ap.add_argument("--frame-every", type=int, default=2, help="GIF frame every k steps")
    ap.add_argument("--no-gif", action="store_true", help="skip episode.gif")
    args = ap.parse_args(argv)

    os.makedirs(args.out, exist_ok=True)
    env = UAVWorldEnv(batch_size=1, seed=args.seed)
    policy = heuristic_policy(env) if args.policy == "heuristic" else random_policy(env)
    rollout, frames = fly_episode(env, policy, max_steps=args.max_steps,
                                  render=not args.no_gif, frame_every=args.frame_every)
    # the start frame: the rollout's first tensordict holds the deployed world
    from PIL import Image

    frame_path = os.path.join(args.out, "frame.png")
    Image.fromarray(env.render(rollout[:1], 0)).save(frame_path)
    traj_path = os.path.join(args.out, "trajectory.png")
    plot_trajectory(rollout, env.config, threats=rollout[-1]["next", "state"], path=traj_path,
                    title=f"{args.policy} controller, seed {args.seed}")
    paths = [frame_path, traj_path]
    if not args.no_gif:
        fps = max(1.0, 1.0 / (env.config.dt * args.frame_every))  # real time
        paths.append(write_gif(frames, os.path.join(args.out, "episode.gif"), fps=fps))

    last = rollout[-1]["next"]
    result = {
        "outcome": Outcome(int(last["outcome"])).name,
        "path_length_m": float(last["path_length"]),
        "flight_time_s": float(last["flight_time"]),
        "steps": len(rollout),
        "return": float(rollout["next", "reward"].sum()),
        "files": paths,
    }
    print(f"policy={args.policy} seed={args.seed}: outcome {result['outcome']}, "
          f"path length {result['path_length_m']:.1f} m, flight time "
          f"{result['flight_time_s']:.1f} s ({result['steps']} steps, return "
          f"{result['return']:.2f})")
    for path in paths:
        print(f"  wrote {path}")
    return result


def cli() -> int:
    """The ``uav-demo`` console script: :func:`main` on ``sys.argv``, exit status 0.

    A console script exits with what its function returns, so this returns the status rather
    than :func:`main`'s result dict (which ``sys.exit`` would print and exit 1 on)."""
    main()
    return 0


if __name__ == "__main__":
    sys.exit(cli())
