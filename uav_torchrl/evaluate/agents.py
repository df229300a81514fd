"""The agents an evaluation flies: exported policies found by pattern, and the hand-written
controller.

A policy set is named by a pattern with ``{experiment}`` and ``{seed}`` placeholders, e.g.
``outputs/reference/policies/{experiment}/seed{seed}.pt``; every seed found is used, a missing
experiment is a warning and its rows are absent. Each agent flies the evaluation's world with
only the fields that define *its* interface taken from its own policy file
(:data:`AGENT_FIELDS`: observation encoding and history, discrete actions and their speed); the worlds
themselves (threats, disturbances, physics) are the evaluation's, the same for every agent.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tensordict import TensorDictBase

from uav_torchrl.controllers import observation_heuristic
from uav_torchrl.envs import UAVWorldConfig

__all__ = ["AGENT_FIELDS", "HEURISTIC", "PLANNER", "EvalAgent", "discover_agents",
           "heuristic_agent", "planner_agent", "file_digest", "pattern_regex"]

log = logging.getLogger(__name__)

#: World fields that belong to an agent's interface, taken from its policy file.
AGENT_FIELDS = ("observation_encoding", "observation_history", "discrete_actions", "discrete_speed")
#: Row name of the hand-written controller.
HEURISTIC = "heuristic"
#: Row name of the planner that knows the world (:mod:`uav_torchrl.planners`).
PLANNER = "planner"
#: The sources a planner's flights depend on (their digests are its cache identity).
_PLANNER_SOURCES = ("planners/mppi.py", "planners/cost_to_go.py", "envs/world_step.py",
                    "envs/dynamics.py", "envs/params.py")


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

    ``policy_path`` is ``None`` for the controller and the planner; ``planner`` holds the
    planner's settings (:class:`~uav_torchrl.planners.PlannerConfig` fields); ``run_dir`` is
    the training run (metrics, critic, checkpoint) when it exists.
    """

    name: str
    seed: int
    policy_path: Path | None = None
    run_dir: Path | None = None
    planner: dict | None = None
    _loaded: tuple | None = field(default=None, repr=False)

    @property
    def digest(self) -> str:
        """What its flights depend on: the policy file's bytes; for the planner its settings and
        the sources of its rollouts."""
        if self.planner is not None:
            root = Path(__file__).resolve().parents[1]
            blob = json.dumps({"settings": self.planner, "sources": [
                file_digest(root / f) for f in _PLANNER_SOURCES]}, sort_keys=True).encode()
            return f"{PLANNER}:{hashlib.sha256(blob).hexdigest()}"
        return file_digest(self.policy_path) if self.policy_path else HEURISTIC

    @property
    def checkpoint(self) -> Path | None:
        """The run's ``checkpoints/last.pt`` if present (it holds the critic)."""
        if self.run_dir is None:
            return None
        path = self.run_dir / "checkpoints" / "last.pt"
        return path if path.is_file() else None

    @property
    def critic_path(self) -> Path | None:
        """The file the attack's critic comes from, the first that exists of: the critic file
        beside the policy (``seed<k>.critic.pt`` beside ``seed<k>.pt``, ``critic.pt`` beside a
        run's ``policy.pt``), the run's ``critic.pt``, the run's ``checkpoints/last.pt``."""
        from uav_torchrl.pipeline.export import CRITIC_FILE, critic_companion

        candidates = []
        if self.policy_path is not None:
            candidates.append(critic_companion(self.policy_path))
        if self.run_dir is not None:
            candidates.append(self.run_dir / CRITIC_FILE)
        found = next((p for p in candidates if p.is_file()), None)
        return found or self.checkpoint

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
        """``td -> td`` writing ``"action"`` from ``"observation"`` (batch ``[*B]``); the planner
        reads the true world state ``"state"`` instead, and the disturbances of ``world`` size
        its margin."""
        if self.planner is not None:
            from uav_torchrl.planners import MPPIPlanner

            return MPPIPlanner(world, self.planner)
        if self.policy_path is None:
            return observation_heuristic(world)
        return self._load()[0]

    def critic(self, world: UAVWorldConfig) -> Callable[[TensorDictBase], TensorDictBase] | None:
        """The agent's target critic Q'(s, a) from :attr:`critic_path`, or ``None`` without one.

        ``world``: the agent's world (its observation encoding and action spec). A critic file
        is read with :func:`~uav_torchrl.pipeline.export.load_critic`; from a checkpoint the
        agent is rebuilt from ``<run_dir>/config.yaml`` and the checkpoint's loss.
        """
        path = self.critic_path
        if path is None:
            return None
        if path == self.checkpoint:
            from uav_torchrl.pipeline.critic import agent_from_checkpoint

            return agent_from_checkpoint(self.run_dir, world)[0].target_critic
        from uav_torchrl.pipeline.export import load_critic

        critic, info = load_critic(path)
        if (info.observation_dim != world.observation_size
                or info.action["discrete"] != world.discrete_actions):
            raise ValueError(f"{path}: a critic of {info.observation_dim} observations and "
                             f"{'discrete' if info.action['discrete'] else 'continuous'} actions, "
                             f"but {self.name} seed {self.seed} observes {world.observation_size} "
                             f"and acts {'discretely' if world.discrete_actions else 'continuously'}")
        return critic


def heuristic_agent() -> EvalAgent:
    """The hand-written controller of :mod:`uav_torchrl.controllers` (one row, seed 0)."""
    return EvalAgent(HEURISTIC, 0)


def planner_agent(settings: dict) -> EvalAgent:
    """The planner of :mod:`uav_torchrl.planners` with ``settings`` (one row, its seed)."""
    from uav_torchrl.planners import PlannerConfig

    cfg = PlannerConfig.from_mapping(settings)  # bad settings are refused here, by name
    return EvalAgent(PLANNER, cfg.seed, planner=dataclasses.asdict(cfg))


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
