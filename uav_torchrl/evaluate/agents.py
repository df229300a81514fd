"""The agents an evaluation flies: exported policies found by pattern, and the hand-written
controller.

A policy set is named by a pattern with ``{experiment}`` and ``{seed}`` placeholders, e.g.
``outputs/reference/policies/{experiment}/seed{seed}.pt``; every seed found is used, a missing
experiment is a warning and its rows are absent. Each agent flies the evaluation's world with
only the fields that define *its* interface taken from its own policy file
(:data:`AGENT_FIELDS`: observation encoding, discrete actions and their speed); the worlds
themselves (threats, disturbances, physics) are the evaluation's, the same for every agent.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDictBase

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv

__all__ = ["AGENT_FIELDS", "HEURISTIC", "EvalAgent", "discover_agents", "heuristic_agent",
           "observation_heuristic", "file_digest", "pattern_regex"]

log = logging.getLogger(__name__)

#: World fields that belong to an agent's interface, taken from its policy file.
AGENT_FIELDS = ("observation_encoding", "discrete_actions", "discrete_speed")
#: Row name of the hand-written controller.
HEURISTIC = "heuristic"


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def pattern_regex(pattern: str, experiment: str) -> re.Pattern:
    """Regex of ``pattern`` with ``{experiment}`` fixed and ``{seed}`` an integer group."""
    if "{seed}" not in pattern:
        raise ValueError(f"policies={pattern!r}: the pattern needs a {{seed}} placeholder")
    parts = pattern.split("{seed}")
    body = r"(\d+)".join(re.escape(p.replace("{experiment}", experiment)) for p in parts)
    return re.compile(f"^{body}$")


@dataclass
class EvalAgent:
    """One row of the evaluation: ``name`` (experiment or ``heuristic``) and ``seed``.

    ``policy_path`` is ``None`` for the controller; ``run_dir`` is the training run (metrics,
    checkpoint) when it exists.
    """

    name: str
    seed: int
    policy_path: Path | None = None
    run_dir: Path | None = None
    _loaded: tuple | None = field(default=None, repr=False)

    @property
    def digest(self) -> str:
        return file_digest(self.policy_path) if self.policy_path else HEURISTIC

    @property
    def checkpoint(self) -> Path | None:
        """The run's ``checkpoints/last.pt`` if present (it holds the critic)."""
        if self.run_dir is None:
            return None
        path = self.run_dir / "checkpoints" / "last.pt"
        return path if path.is_file() else None

    def _load(self):
        if self._loaded is None:
            from uav_torchrl.pipeline.export import load_policy

            self._loaded = load_policy(self.policy_path)
        return self._loaded

    def world(self, eval_world: UAVWorldConfig) -> UAVWorldConfig:
        """The evaluation's world with this agent's :data:`AGENT_FIELDS`."""
        if self.policy_path is None:
            return dataclasses.replace(eval_world, discrete_actions=False)
        trained = self._load()[1]
        return dataclasses.replace(eval_world, **{k: getattr(trained, k) for k in AGENT_FIELDS})

    def policy(self, world: UAVWorldConfig) -> Callable[[TensorDictBase], TensorDictBase]:
        """``td -> td`` writing ``"action"`` from ``"observation"`` (batch ``[*B]``)."""
        if self.policy_path is None:
            return observation_heuristic(world)
        return self._load()[0]

    def critic(self, world: UAVWorldConfig) -> Callable[[TensorDictBase], TensorDictBase] | None:
        """The run's target critic Q'(s, a) rebuilt from its checkpoint, or ``None``.

        Exported policy files hold the actor only; the critic comes from
        ``<run_dir>/checkpoints/last.pt`` (the agent is rebuilt from ``<run_dir>/config.yaml``).
        """
        ckpt = self.checkpoint
        if ckpt is None:
            return None
        from omegaconf import OmegaConf

        from uav_torchrl.pipeline.agent import build_agent
        from uav_torchrl.pipeline.checkpoint import load_file
        from uav_torchrl.pipeline.run import resolve_config

        cfg = resolve_config(OmegaConf.load(self.run_dir / "config.yaml"))
        env = UAVWorldEnv(world, batch_size=1, seed=0)
        agent = build_agent(cfg, world.observation_size, env.action_spec_unbatched, seed=cfg.seed,
                            device=torch.device("cpu"))
        agent.loss.load_state_dict(load_file(ckpt, kind="checkpoint")["loss"])
        return agent.target_critic


def heuristic_agent() -> EvalAgent:
    """The hand-written controller of :mod:`uav_torchrl.demo` (one row, seed 0)."""
    return EvalAgent(HEURISTIC, 0)


def discover_agents(experiments: dict[str, str], policies: str, runs: str | None) -> list[EvalAgent]:
    """Every ``(experiment, seed)`` whose policy file matches ``policies``.

    ``experiments`` maps the report's names to the names in the files (usually the same);
    ``runs`` is the pattern of the training run directories (``None``: none). An experiment
    without any policy file is logged as a warning and left out.
    """
    agents: list[EvalAgent] = []
    for name, file_name in experiments.items():
        glob = policies.replace("{experiment}", file_name).replace("{seed}", "*")
        rx = pattern_regex(policies, file_name)
        found = []
        root = Path(glob).anchor or "."
        rel = str(Path(glob).relative_to(root)) if Path(glob).is_absolute() else glob
        for p in sorted(Path(root).glob(rel)):
            m = rx.match(str(p) if Path(glob).is_absolute() else str(p.relative_to(".")))
            if m:
                found.append((int(m.group(1)), p))
        if not found:
            log.warning("experiment %s: no policy file matches %s; its rows are absent", name, glob)
            continue
        for seed, path in sorted(found):
            run_dir = None
            if runs:
                d = Path(runs.replace("{experiment}", file_name).replace("{seed}", str(seed)))
                run_dir = d if d.is_dir() else None
            agents.append(EvalAgent(name, seed, path, run_dir))
    return agents


def observation_heuristic(world: UAVWorldConfig) -> Callable[[TensorDictBase], TensorDictBase]:
    """:func:`uav_torchrl.demo.heuristic_policy` reading only the ``observation`` (eq. (3)).

    Position, heading, ranges and target are decoded from the normalised observation
    (``raw = obs * obs_scale + obs_offset``), so the controller sees what the learners see and
    an attack on the observation reaches it too. Works on any batch shape ``[*B]``.
    """
    from uav_torchrl.demo import heuristic_policy

    env = UAVWorldEnv(dataclasses.replace(world, discrete_actions=False), batch_size=1, seed=0)
    inner = heuristic_policy(env)
    scale, offset = env.params["obs_scale"], env.params["obs_offset"]
    n, r = scale.shape[-1], world.num_rays

    def policy(td: TensorDictBase) -> TensorDictBase:
        obs = td["observation"]
        batch = obs.shape[:-1]
        raw = obs[..., :n].reshape(-1, n) * scale + offset
        from tensordict import TensorDict

        flat = TensorDict({"position": raw[:, 0:2], "heading": raw[:, 4:5],
                           "ranges": raw[:, 6:6 + r], "target": raw[:, -2:]}, [raw.shape[0]])
        action = inner(flat)["action"]
        td.set("action", action.reshape(*batch, action.shape[-1]))
        return td

    return policy
