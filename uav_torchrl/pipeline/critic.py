"""A run's target critic from its checkpoint, and ``critic.pt`` for runs from before it existed.

``python -m uav_torchrl.pipeline.critic RUN_DIR...`` writes ``RUN_DIR/critic.pt`` (what training
now writes at the end of a run, :func:`~uav_torchrl.pipeline.export.export_critic`) from
``RUN_DIR/checkpoints/last.pt``: the last checkpoint is written when the run ends, so it holds
the critic of the exported policy. It reads ``config.yaml`` (checked against ``run.json``'s
digest when there is one) and the checkpoint, and writes nothing else in the run directory.
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

import torch
from omegaconf import DictConfig

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.agent import Agent, build_agent, critic_atoms
from uav_torchrl.pipeline.checkpoint import RUN_FORMAT
from uav_torchrl.pipeline.config import resolve_config, world_config
from uav_torchrl.pipeline.export import CRITIC_FILE, export_critic
from uav_torchrl.pipeline.run_dir import read_json, read_run_config
from uav_torchrl.pipeline.safe_files import CorruptFileError, FileError, load_file

__all__ = ["agent_from_checkpoint", "critic_from_checkpoint", "main"]


def agent_from_checkpoint(run_dir: str | os.PathLike,
                          world: UAVWorldConfig | None = None) -> tuple[Agent, DictConfig]:
    """The agent of a run directory with the weights of its ``checkpoints/last.pt``, on the CPU.

    ``world``: the world whose specs the networks are built for (default: the run's). Returns
    ``(agent, cfg)``. Errors name the file: ``FileNotFoundError``, or a
    :class:`~uav_torchrl.pipeline.safe_files.FileError` for a damaged or foreign one.
    """
    run_dir = Path(run_dir)
    marker = run_dir / "run.json"
    digest = read_json(marker).get("config_sha256") if marker.is_file() else None
    cfg = resolve_config(read_run_config(run_dir / "config.yaml", digest))
    world = world or world_config(cfg)
    ckpt = run_dir / "checkpoints" / "last.pt"
    state = load_file(ckpt, kind="checkpoint", map_location="cpu")
    if not isinstance(state, dict) or state.get("format") != RUN_FORMAT:
        raise CorruptFileError(f"{ckpt}: not a uav_torchrl checkpoint of format {RUN_FORMAT}")
    with warnings.catch_warnings():  # the loss is only read here: no target updater needed
        warnings.filterwarnings("ignore", "No target network updater", UserWarning)
        agent = build_agent(cfg, world.observation_size,
                            UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched,
                            seed=cfg.seed, device=torch.device("cpu"))
    agent.loss.load_state_dict(state["loss"])
    return agent, cfg


def critic_from_checkpoint(run_dir: str | os.PathLike, path: str | os.PathLike | None = None) -> Path:
    """Write the target critic of a run's ``checkpoints/last.pt`` to ``path`` (default
    ``<run_dir>/critic.pt``) as training writes it at the end of a run; return the path."""
    run_dir = Path(run_dir)
    agent, cfg = agent_from_checkpoint(run_dir)
    return export_critic(path or run_dir / CRITIC_FILE, agent.loss, algorithm=cfg.algo.name,
                         network=cfg.network, world=cfg.env.world, atoms=critic_atoms(cfg.algo))


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.pipeline.critic",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR",
                    help="run directories with checkpoints/last.pt; each gets critic.pt")
    args = ap.parse_args(argv)
    written = []
    for run in args.runs:
        try:
            path = critic_from_checkpoint(run)
        except (FileError, FileNotFoundError) as err:
            raise SystemExit(f"error: {err}") from None
        print(f"{path}: {path.stat().st_size / 1024:.0f} kB")
        written.append(path)
    return written


if __name__ == "__main__":
    main()
