"""Structured configs of the training pipeline (Hydra / OmegaConf schema).

Every key a run accepts is declared here with its type and paper default; Hydra merges the
YAML files of ``conf/`` onto :class:`TrainConfig`, so a misspelt key or an enum value that is
not allowed fails at composition, before any work, with a message naming the key.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import List, Optional

from hydra.core.config_store import ConfigStore

from uav_torchrl.envs.config import UAVWorldConfig

__all__ = [
    "Algorithm", "Noise", "LoggerBackend", "EnvConf", "NetworkConf", "AlgoConf", "TricksConf",
    "AttackConf", "ExplorationConf", "TrainerConf", "LoggerConf", "TrainConfig", "register_configs",
]


class Algorithm(str, enum.Enum):
    dqn = "dqn"
    ddpg = "ddpg"
    td3 = "td3"
    sac = "sac"


class Noise(str, enum.Enum):
    """Action noise added to a deterministic actor: Ornstein-Uhlenbeck (temporally
    correlated, the paper's), white Gaussian, or none."""

    ou = "ou"
    gaussian = "gaussian"
    none = "none"


class LoggerBackend(str, enum.Enum):
    csv = "csv"
    tensorboard = "tensorboard"


class Activation(str, enum.Enum):
    relu = "relu"
    tanh = "tanh"
    elu = "elu"


@dataclass
class EnvConf:
    """The training world: ``batch_size`` worlds of :class:`UAVWorldConfig` on ``device``.

    Training steps without the NaN/inf action check (``world.check_actions=false``: the
    policy's actions are finite by construction, and the check is the step's only host sync).
    The policy observes eq. (3) followed by the target's bearing and distance
    (``world.observation_encoding=relative``, 43 values): on eq. (3) alone (``paper``, the
    env's own default, restored by ``+settings=paper``) Robust-DDPG plateaus at 80-88 % hit
    over 3200 learning episodes, below the paper's 92.6 % (README "Modelling choices").
    The copies of the world state (``world.output_kinematics=false``: ``position``, ``speed``,
    ``ranges``, ...) are not written; nothing in the pipeline reads them and the collector
    stacks every entry of every frame.
    """

    batch_size: int = 1
    device: str = "cpu"
    world: UAVWorldConfig = field(default_factory=lambda: UAVWorldConfig(
        check_actions=False, observation_encoding="relative", output_kinematics=False))


@dataclass
class NetworkConf:
    """Hidden layers of actor and critic (paper: 38 x 100 x 100 x 2 and 40 x 100 x 100 x 1)."""

    hidden: List[int] = field(default_factory=lambda: [100, 100])
    activation: Activation = Activation.relu


@dataclass
class AlgoConf:
    """The off-policy learner: loss, optimiser and replay settings (paper Section 4.1).

    Paper values except three, chosen from runs (README "Modelling choices"): the targets are
    soft-updated after every update (``target_update_interval=1``; paper K = 200, with which
    DDPG had not learnt after 275 episodes), DDPG / TD3 explore with white Gaussian noise
    (``exploration_noise=gaussian``; the paper's OU, ``ou``, caps even a 93 %-hit controller at
    28 % hit while it explores), and the replay holds 1 M transitions (``buffer_size``; the
    paper's D = 10 k holds the last ~150 of our episodes, and every algorithm run with both
    sizes over the protocol did better with 1 M).
    """

    name: Algorithm = Algorithm.ddpg
    gamma: float = 0.9
    actor_lr: float = 1e-4
    critic_lr: float = 1e-4
    adam_eps: float = 1e-8
    batch_size: int = 256
    buffer_size: int = 1_000_000
    learning_starts: int = 256
    tau: float = 0.01
    target_update_interval: int = 1
    loss_function: str = "l2"
    exploration_noise: Noise = Noise.gaussian
    #: DDPG / TD3: lambda of lambda * mean(u^2) added to the actor loss, u the actor's pre-tanh
    #: output (0: none, the paper's actor loss).
    actor_logit_penalty: float = 0.0
    epsilon_greedy: bool = False
    #: DDPG / TD3 / SAC: evaluate the update's loss (forward and backward) through torch.compile
    #: where a compiler works (off with UAV_TORCHRL_COMPILE=0, and for DQN); results
    #: agree with the eager update to float32 rounding (README "The update").
    compile_update: bool = True
    # TD3 only: target policy smoothing and TD3's own *delayed policy update* (another idea
    # than the paper's delayed learning).
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    # SAC only.
    alpha_init: float = 1.0
    alpha_lr: float = 3e-4
    # DQN only.
    double_dqn: bool = False


@dataclass
class TricksConf:
    """The paper's three tricks as independent switches (Section 3.2)."""

    delayed_learning: bool = False
    adversarial_attack: bool = False
    mixed_exploration: bool = False


@dataclass
class AttackConf:
    """Adversarial attack (Algorithm 2): from episode ``attack_point`` on, ``num_candidates``
    Gaussian perturbations of std ``sigma`` (normalised observation units).

    ``sigma`` is 0.05, not the paper's 0.5 (``+settings=paper`` restores it): in our
    normalised observation, 0.5 makes every attacked episode crash (0 hits in 646 attacked
    episodes over two seeds), while the paper counts 92.6 % hits over its last 500 learning
    episodes, all attacked. 0.05 is the largest value of our sweep (0.05, 0.1, 0.2, 0.5) at
    which attacked episodes still hit above 92 % (README "Modelling choices").
    """

    attack_point: int = 4000
    sigma: float = 0.05
    num_candidates: int = 5


@dataclass
class ExplorationConf:
    """Epsilon schedule eps_t = max(eps_t - eps_lr * eps_grad, eps_min) and OU(mu, theta, sigma)."""

    eps_init: float = 0.5
    eps_min: float = 1e-4
    eps_lr: float = 1e-4
    eps_grad: float = 0.4
    ou_mu: float = 0.0
    ou_theta: float = 0.15
    ou_sigma: float = 0.4
    #: OU time step per env step (N <- N + theta (mu - N) dt + sigma sqrt(dt) W).
    ou_dt: float = 1.0
    #: std of white Gaussian action noise (``algo.exploration_noise=gaussian``), action units.
    gaussian_sigma: float = 0.1


@dataclass
class TrainerConf:
    """Protocol of Experiment I: learning, then exploiting with motion disturbances."""

    learning_episodes: int = 5000
    exploiting_episodes: int = 2000
    exploit_sigma_xdot: float = 10.0
    exploit_sigma_ydot: float = 10.0
    exploit_sigma_psidot_deg: float = 5.0
    rate_window: int = 500
    checkpoint_every: int = 100
    #: every this many learning episodes, export the policy to
    #: ``snapshots/policy_ep<episodes>.pt`` (0: none); the exported ``policy.pt`` is the last
    snapshot_every: int = 0
    #: collector steps per batch (frames per batch = env.batch_size x this)
    steps_per_batch: int = 1
    #: show a progress bar (episodes, rolling rates, epsilon)
    progress: bool = True
    #: cap on the updates made after one collected batch (the rest waits in the backlog)
    max_updates_per_batch: Optional[int] = None
    #: updates per scheduled step, the update-to-data ratio (1: Algorithm 1's one update per
    #: step of a finished episode, or per frame without delayed learning; 0.25: one per four)
    utd_ratio: float = 1.0
    #: every this many collected frames, and at the end, fly the deterministic policy on the
    #: validation worlds, clean and disturbed, and append a row to eval.csv (0: never)
    eval_every_frames: int = 20_000
    #: validation worlds, deployed from seeds eval_seed + i (one batched env per condition)
    eval_worlds: int = 200
    #: first validation world seed; 200000 keeps them apart from the report's worlds (100000 +
    #: i, conf/evaluate.yaml) and the training stream (the env's generator seeded by `seed`)
    eval_seed: int = 200_000
    #: seed of the validation flights' motion disturbances (the same draws at every evaluation)
    eval_noise_seed: int = 17
    #: stop the run cleanly (checkpoint, policy.pt, best.pt, summary) after this many seconds
    #: of wall time (null: no limit)
    max_wall_s: Optional[float] = None
    #: stop the run cleanly after an evaluation whose disturbed validation hit rate is at
    #: least this (a fraction; null: never)
    stop_at_hit: Optional[float] = None


@dataclass
class LoggerConf:
    backend: LoggerBackend = LoggerBackend.csv


@dataclass
class TrainConfig:
    """Root config of ``python -m uav_torchrl.train``."""

    env: EnvConf = field(default_factory=EnvConf)
    algo: AlgoConf = field(default_factory=AlgoConf)
    network: NetworkConf = field(default_factory=NetworkConf)
    tricks: TricksConf = field(default_factory=TricksConf)
    attack: AttackConf = field(default_factory=AttackConf)
    exploration: ExplorationConf = field(default_factory=ExplorationConf)
    trainer: TrainerConf = field(default_factory=TrainerConf)
    logger: LoggerConf = field(default_factory=LoggerConf)
    experiment_name: str = "ddpg"
    seed: int = 0
    device: str = "cpu"
    #: torch intra-op threads; the paper's small MLPs run fastest single-threaded on CPU
    #: (several threads per process oversubscribe a small machine). None: torch's default.
    threads: Optional[int] = 1
    resume: Optional[str] = None
    output_dir: Optional[str] = None


def register_configs() -> None:
    """Register :class:`TrainConfig` as ``train_schema`` in Hydra's ConfigStore."""
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
