"""Fly one demo episode with a hand-written controller and save pictures of it.

Run::

    python -m uav_torchrl.demo [--out outputs/demo] [--seed 0] [--policy {heuristic,random}]

writes ``frame.png`` (the world at the start, like the paper's Figure 6), ``trajectory.png``
(the flown path coloured by speed, like Figure 8) and ``episode.gif`` into ``--out`` and prints
the outcome, path length and flight time.

The heuristic controller (:func:`heuristic_policy`) needs no training: it steers towards the
target and, when the LiDAR sees something near, slows down and turns to the clearer side.
It is vectorised over the env's batch of worlds.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Callable

import torch

from uav_torchrl.envs import Outcome, UAVWorldEnv
from uav_torchrl.envs.dynamics import wrap_angle
from uav_torchrl.envs.render import fly_episode, plot_trajectory, write_gif

__all__ = ["heuristic_policy", "random_policy", "main"]


def heuristic_policy(env: UAVWorldEnv, *, goal_gain: float = 1.5, cruise: float = 0.35,
                     caution: float = 0.4, look_deg: float = 25.0) -> Callable:
    """A reactive controller for ``env`` as a callable ``td -> td`` writing ``"action"`` [B, 2].

    Per world (units m, rad): ``err`` = target bearing - heading (wrapped, > 0: target on the
    left). Free flight: a_phi = -goal_gain * err / (pi / 2) clipped to [-1, 1] (a positive roll
    turns clockwise, eq. (1)), a_v = ``cruise`` (speed command (1 - a_v) v_max). Danger
    ``w`` in [0, 1] = 1 - min range / D_s over the rays within ``look_deg`` of the heading; the
    roll command is blended towards a hard turn to the side whose rays see farther
    (``(1 - w) * goal + w * avoid``), and a_v rises by ``caution * w`` (slow down near threats,
    which also tightens the turn radius). Discrete envs get the sign of the roll command + 1.
    """
    p = env.params
    offsets = p["ray_offsets"]  # [R] rad, negative = right of the heading
    sensor_range = p["sensor_range"]
    look = offsets.abs() <= math.radians(look_deg)
    right = (offsets < 0).to(torch.float32)
    left = (offsets > 0).to(torch.float32)
    discrete = env.config.discrete_actions

    def policy(td):
        pos, target = td["position"], td["target"]  # [B, 2] m
        heading = td["heading"].squeeze(-1)  # [B] rad
        ranges = td["ranges"]  # [B, R] m
        rel = target - pos
        err = wrap_angle(torch.atan2(rel[:, 1], rel[:, 0]) - heading)
        goal = torch.clamp(-goal_gain * err / (math.pi / 2), -1.0, 1.0)
        near = torch.where(look, ranges, sensor_range).amin(-1)  # [B] m
        danger = torch.clamp(1.0 - near / sensor_range, 0.0, 1.0)
        clear_right = (ranges * right).sum(-1) / right.sum().clamp(min=1)
        clear_left = (ranges * left).sum(-1) / left.sum().clamp(min=1)
        # turn right (positive roll, clockwise) when the right side is clearer; ties: keep
        # the side the goal asks for
        avoid = torch.where(clear_right > clear_left, 1.0,
                            torch.where(clear_right < clear_left, -1.0, torch.sign(goal)))
        w = danger.sqrt()
        a_phi = torch.clamp((1 - w) * goal + w * avoid, -1.0, 1.0)
        if discrete:
            action = (torch.sign(torch.where(a_phi.abs() < 0.2, 0.0, a_phi)) + 1).to(torch.int64)
        else:
            a_v = torch.clamp(cruise + caution * danger, 0.0, 1.0)
            action = torch.stack((a_v, a_phi), -1)
        td.set("action", action)
        return td

    return policy


def random_policy(env: UAVWorldEnv) -> Callable:
    """Uniform random actions from ``env.action_spec``."""

    def policy(td):
        td.set("action", env.action_spec.rand())
        return td

    return policy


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


if __name__ == "__main__":
    main()
