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
    tqc = "tqc"


class Noise(str, enum.Enum):
    """Action noise added to a deterministic actor: Ornstein-Uhlenbeck (temporally
    correlated, the paper's), white Gaussian, or none."""

    ou = "ou"
    gaussian = "gaussian"
    none = "none"


class LoggerBackend(str, enum.Enum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"
    mlflow = "mlflow"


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
    over 3200 learning episodes, below the paper's 92.6 % (docs/modelling-choices.md).
    The copies of the world state (``world.output_kinematics=false``: ``position``, ``speed``,
    ``ranges``, ...) are not written; nothing in the pipeline reads them and the collector
    stacks every entry of every frame.
    """

    #: worlds stepped together per collector step (B)
    batch_size: int = 1
    #: device of the env (its tensors and the collector's batches)
    device: str = "cpu"
    #: the world: every field of uav_torchrl.envs.UAVWorldConfig, as env.world.<field>
    world: UAVWorldConfig = field(default_factory=lambda: UAVWorldConfig(
        check_actions=False, observation_encoding="relative", output_kinematics=False))


@dataclass
class NetworkConf:
    """Hidden layers of actor and critic (paper: 38 x 100 x 100 x 2 and 40 x 100 x 100 x 1)."""

    #: widths of the hidden layers, shared by actor and critic
    hidden: List[int] = field(default_factory=lambda: [100, 100])
    #: activation after each hidden layer
    activation: Activation = Activation.relu
    #: LayerNorm before each hidden activation of the DDPG / TD3 / SAC critics (actors unchanged)
    critic_layer_norm: bool = False
    #: LayerNorm before each hidden activation of the DDPG / TD3 / SAC actors (critics unchanged)
    actor_layer_norm: bool = False


@dataclass
class AlgoConf:
    """The off-policy learner: loss, optimiser and replay settings (paper Section 4.1).

    Paper values except three, chosen from runs (docs/modelling-choices.md): the targets are
    soft-updated after every update (``target_update_interval=1``; paper K = 200, with which
    DDPG had not learnt after 275 episodes), DDPG / TD3 explore with white Gaussian noise
    (``exploration_noise=gaussian``; the paper's OU, ``ou``, caps even a 93 %-hit controller at
    28 % hit while it explores), and the replay holds 1 M transitions (``buffer_size``; the
    paper's D = 10 k holds the last ~150 of our episodes, and every algorithm run with both
    sizes over the protocol did better with 1 M).
    """

    #: the learner: dqn, ddpg, td3, sac or tqc (experiments set it; the tricks compose with any)
    name: Algorithm = Algorithm.ddpg
    #: discount factor of the TD target (paper 0.9)
    gamma: float = 0.9
    #: steps of the TD target: the rewards of the next n steps of the same world, discounted,
    #: then gamma^n Q'(s_{t+n}); fewer where the episode ends (1: TD(0), the paper's)
    n_steps: int = 1
    #: Adam learning rate of the actor (paper 1e-4)
    actor_lr: float = 1e-4
    #: Adam learning rate of the critic(s) (paper 1e-4)
    critic_lr: float = 1e-4
    #: Adam's epsilon, every optimiser
    adam_eps: float = 1e-8
    #: transitions per update's mini-batch (paper 256)
    batch_size: int = 256
    #: replay capacity in transitions (paper D = 10 k; ours 1 M, see the class docstring)
    buffer_size: int = 1_000_000
    #: transitions in the buffer before the first update (scheduled updates before are dropped)
    learning_starts: int = 256
    #: soft target update factor (paper 0.01)
    tau: float = 0.01
    #: updates between soft target updates (paper K = 200; ours 1)
    target_update_interval: int = 1
    #: distance of the critic loss: l2, l1 or smooth_l1
    loss_function: str = "l2"
    #: DDPG / TD3 action noise: ou (the paper's), gaussian or none
    exploration_noise: Noise = Noise.gaussian
    #: DDPG / TD3: lambda of lambda * mean(u^2) added to the actor loss, u the actor's pre-tanh
    #: output (0: none, the paper's actor loss).
    actor_logit_penalty: float = 0.0
    #: epsilon-greedy branch without the mixed-exploration trick (DQN's exploration)
    epsilon_greedy: bool = False
    #: DDPG / TD3 / SAC: evaluate the update's loss (forward and backward) through torch.compile
    #: where a compiler works (off with UAV_TORCHRL_COMPILE=0, and for DQN); results
    #: agree with the eager update to float32 rounding (docs/benchmarks.md).
    compile_update: bool = True
    # TD3 only: target policy smoothing and TD3's own *delayed policy update* (another idea
    # than the paper's delayed learning).
    #: TD3: std of the target policy smoothing noise (action units)
    policy_noise: float = 0.2
    #: TD3: clip of the target policy smoothing noise
    noise_clip: float = 0.5
    #: TD3: critic updates per actor and target update
    policy_delay: int = 2
    # SAC and TQC.
    #: SAC: initial entropy temperature
    alpha_init: float = 1.0
    #: SAC: Adam learning rate of the temperature
    alpha_lr: float = 3e-4
    # TQC only: SAC with distributional critics (Kuznetsov et al. 2020, TorchRL's TQCLoss).
    #: TQC: critics in the ensemble
    tqc_critics: int = 5
    #: TQC: return atoms (quantiles) each critic predicts
    tqc_atoms: int = 25
    #: TQC: highest atoms dropped per critic from the pooled target (the truncation)
    tqc_drop: int = 2
    # DQN only.
    #: DQN: double-DQN target
    double_dqn: bool = False


@dataclass
class TricksConf:
    """The paper's three tricks as independent switches (Section 3.2)."""

    #: Algorithm 1: defer the updates of an episode to its end
    delayed_learning: bool = False
    #: Algorithm 2: perturb observations towards a lower Q' from attack.attack_point on
    adversarial_attack: bool = False
    #: Algorithm 3: epsilon-greedy over the noisy actor (the exploration schedule below)
    mixed_exploration: bool = False


@dataclass
class AttackConf:
    """Adversarial attack (Algorithm 2): from episode ``attack_point`` on, ``num_candidates``
    Gaussian perturbations of std ``sigma`` (normalised observation units).

    ``sigma`` is 0.05, not the paper's 0.5 (``+settings=paper`` restores it): in our
    normalised observation, 0.5 makes every attacked episode crash (0 hits in 646 attacked
    episodes over two seeds), while the paper counts 92.6 % hits over its last 500 learning
    episodes, all attacked. 0.05 is the largest value of our sweep (0.05, 0.1, 0.2, 0.5) at
    which attacked episodes still hit above 92 % (docs/modelling-choices.md).
    """

    #: first attacked learning episode (paper 4000)
    attack_point: int = 4000
    #: std of the candidate perturbations, normalised observation units (paper 0.5)
    sigma: float = 0.05
    #: candidate perturbations per step; the one with the lowest Q' is kept
    num_candidates: int = 5


@dataclass
class ExplorationConf:
    """Epsilon schedule eps_t = max(eps_t - eps_lr * eps_grad, eps_min) and OU(mu, theta, sigma)."""

    #: initial epsilon of the greedy branch
    eps_init: float = 0.5
    #: floor of epsilon
    eps_min: float = 1e-4
    #: epsilon's step per collected frame is eps_lr * eps_grad
    eps_lr: float = 1e-4
    #: see eps_lr
    eps_grad: float = 0.4
    #: OU noise mean
    ou_mu: float = 0.0
    #: OU noise mean reversion
    ou_theta: float = 0.15
    #: OU noise scale
    ou_sigma: float = 0.4
    #: OU time step per env step (N <- N + theta (mu - N) dt + sigma sqrt(dt) W).
    ou_dt: float = 1.0
    #: std of white Gaussian action noise (``algo.exploration_noise=gaussian``), action units.
    gaussian_sigma: float = 0.1
    # A planner teacher in the collector (``uav_torchrl.modules.TeacherMix``; continuous
    # actions only): it flies worlds [0, k) of every batch while the learner explores.
    #: share of the collector's worlds the teacher flies, k = round(share x env.batch_size)
    #: (0: no teacher); their transitions go into the replay buffer with the others
    teacher_share: float = 0.0
    #: what the teacher knows: world, memory or sensor (``uav_torchrl.planners.KNOWLEDGE``)
    teacher_knowledge: str = "world"
    #: the teacher's action sequences sampled per decision (``PlannerConfig.samples``)
    teacher_samples: int = 64
    #: the teacher's look-ahead in control steps (``PlannerConfig.horizon``)
    teacher_horizon: int = 40
    #: DDPG / TD3: weight of the Q-filtered behaviour cloning of the teacher's transitions
    #: added to the actor loss (0: the actor learns from the critic alone)
    teacher_bc_weight: float = 0.0


@dataclass
class TrainerConf:
    """Protocol of Experiment I: learning, then exploiting with motion disturbances."""

    #: episodes of the learning stage (paper 5000)
    learning_episodes: int = 5000
    #: episodes of the exploiting stage, deterministic policy under disturbances (paper 2000)
    exploiting_episodes: int = 2000
    #: exploiting stage: std of the x-velocity disturbance, m/s (paper 10)
    exploit_sigma_xdot: float = 10.0
    #: exploiting stage: std of the y-velocity disturbance, m/s (paper 10)
    exploit_sigma_ydot: float = 10.0
    #: exploiting stage: std of the heading-rate disturbance, deg/s (paper 5)
    exploit_sigma_psidot_deg: float = 5.0
    #: episodes of the rolling rates and the learning-stage figures (paper 500)
    rate_window: int = 500
    #: episodes between checkpoints (and at the end and on a signal)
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
    #: end the learning stage once it has collected this many frames, as learning_episodes
    #: does (whichever comes first); the exploiting stage follows (a budget that does not
    #: depend on the episodes' lengths or the machine's load; null: none)
    max_frames: Optional[int] = None
    #: stop the run cleanly after an evaluation whose disturbed validation hit rate is at
    #: least this (a fraction; null: never)
    stop_at_hit: Optional[float] = None


@dataclass
class LoggerConf:
    #: TorchRL logger (torchrl.record.loggers.get_logger): csv or tensorboard (under logs/ of
    #: the run directory), wandb (extra wandb; WANDB_MODE=offline for an offline run) or mlflow
    #: (extra mlflow); a resumed run continues the same logged run
    backend: LoggerBackend = LoggerBackend.csv
    #: the W&B project, or the MLflow experiment
    project: str = "uav_torchrl"
    #: the logged run's name (null: <experiment_name>_seed<seed>_<start time>)
    run_name: Optional[str] = None
    #: MLflow tracking URI (a server or database) or a directory for MLflow's file store
    #: (null: logs/mlruns of the run directory)
    mlflow_uri: Optional[str] = None


@dataclass
class TrainConfig:
    """Root config of ``python -m uav_torchrl.train``."""

    #: the training world and how many run at once
    env: EnvConf = field(default_factory=EnvConf)
    #: the learner (conf/algo/*.yaml)
    algo: AlgoConf = field(default_factory=AlgoConf)
    #: actor and critic layers
    network: NetworkConf = field(default_factory=NetworkConf)
    #: the paper's three tricks
    tricks: TricksConf = field(default_factory=TricksConf)
    #: the adversarial attack's settings
    attack: AttackConf = field(default_factory=AttackConf)
    #: exploration schedules and noise
    exploration: ExplorationConf = field(default_factory=ExplorationConf)
    #: protocol, evaluation, checkpoints, stops
    trainer: TrainerConf = field(default_factory=TrainerConf)
    #: where scalars are logged
    logger: LoggerConf = field(default_factory=LoggerConf)
    #: names the run directory outputs/<experiment_name>/<time> (experiments set it)
    experiment_name: str = "ddpg"
    #: seeds networks, exploration, the training worlds, the attack and the replay sampling
    seed: int = 0
    #: device of the networks and the updates
    device: str = "cpu"
    #: torch intra-op threads; the paper's small MLPs run fastest single-threaded on CPU
    #: (several threads per process oversubscribe a small machine). None: torch's default.
    threads: Optional[int] = 1
    #: a run directory to continue from its last checkpoint (every other key is the run's own)
    resume: Optional[str] = None
    #: the run directory (null: Hydra's, outputs/<experiment_name>/<time>)
    output_dir: Optional[str] = None


def register_configs() -> None:
    """Register :class:`TrainConfig` as ``train_schema`` in Hydra's ConfigStore."""
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
