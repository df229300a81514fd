env:
  batch_size: 256
  device: cpu
  world:
    x_range:
    - -150.0
    - 150.0
    y_range:
    - -200.0
    - 200.0
    num_threats: 24
    threat_density: null
    threat_radius_range:
    - 10.0
    - 20.0
    moving_fraction: 0.5
    threat_density_range:
    - 0.1
    - 0.5
    moving_fraction_range:
    - 0.0
    - 1.0
    threat_speed_range:
    - 1.0
    - 6.0
    spawn_clearance: 10.0
    border_margin: 20.0
    min_start_target_distance: 150.0
    initial_speed: 20.0
    v_max: 45.0
    phi_max: 1.5707963267948966
    lambda_v: 0.2
    lambda_phi: 0.3
    roll_limit_deg: 80.0
    min_turn_speed: 5.0
    min_speed: 0.0
    g: 9.81
    dt: 0.1
    substeps: 4
    sigma_xdot: 15.0
    sigma_ydot: 15.0
    sigma_psidot_deg: 7.5
    discrete_actions: false
    discrete_speed: 20.0
    num_rays: 30
    sensor_half_angle_deg: 45.0
    sensor_range: 40.0
    sense_border: true
    reward_weights:
    - 0.3
    - 0.4
    - 0.15
    - 0.15
    front_half_angle_deg: 15.0
    reward_hit: 10.0
    reward_crash: -50.0
    reward_lost: 0.0
    target_radius: 10.0
    max_steps: 1000
    output_kinematics: false
    output_threats: false
    output_front_distance: false
    output_reward_terms: false
    check_actions: false
    compile_step: false
    observation_encoding: relative
    observation_history: 4
algo:
  name: td3
  gamma: 0.97
  n_steps: 3
  actor_lr: 0.0003
  critic_lr: 0.0003
  adam_eps: 1.0e-08
  batch_size: 256
  buffer_size: 1000000
  learning_starts: 256
  tau: 0.01
  target_update_interval: 1
  loss_function: l2
  exploration_noise: gaussian
  actor_logit_penalty: 0.01
  epsilon_greedy: false
  compile_update: true
  policy_noise: 0.2
  noise_clip: 0.5
  policy_delay: 2
  alpha_init: 1.0
  alpha_lr: 0.0003
  tqc_critics: 5
  tqc_atoms: 25
  tqc_drop: 2
  double_dqn: false
network:
  hidden:
  - 100
  - 100
  activation: relu
  critic_layer_norm: true
  actor_layer_norm: false
tricks:
  delayed_learning: false
  adversarial_attack: false
  mixed_exploration: false
attack:
  attack_point: 4000
  sigma: 0.05
  num_candidates: 5
exploration:
  eps_init: 0.5
  eps_min: 0.0001
  eps_lr: 0.0001
  eps_grad: 0.4
  ou_mu: 0.0
  ou_theta: 0.15
  ou_sigma: 0.4
  ou_dt: 1.0
  gaussian_sigma: 0.1
  teacher_share: 0.0
  teacher_knowledge: world
  teacher_samples: 64
  teacher_horizon: 40
  teacher_bc_weight: 0.0
trainer:
  learning_episodes: 100000
  exploiting_episodes: 0
  exploit_sigma_xdot: 10.0
  exploit_sigma_ydot: 10.0
  exploit_sigma_psidot_deg: 5.0
  rate_window: 500
  checkpoint_every: 1000
  snapshot_every: 0
  steps_per_batch: 1
  progress: false
  max_updates_per_batch: null
  utd_ratio: 0.0625
  eval_every_frames: 50000
  eval_worlds: 200
  eval_seed: 200000
  eval_noise_seed: 17
  max_wall_s: null
  max_frames: 250000
  stop_at_hit: null
logger:
  backend: csv
  project: uav_torchrl
  run_name: null
  mlflow_uri: null
experiment_name: td3
seed: 6
device: cpu
threads: 1
resume: null
output_dir: null
