# Root config of `python -m uav_torchrl.evaluate` (uav_torchrl/evaluate/app.py): Experiments
# I-III, Table 3 and the attacked evaluation of a policy set, written to out_dir as REPORT.md,
# results.json, details.json and PNG figures. Every agent flies the same paired worlds with the
# same settings; nothing here is per algorithm.
defaults:
  - _self_

# Where the policies and the training runs are ({experiment} and {seed} are filled in; every
# seed found is used, a missing experiment is a warning and its rows are absent).
root: outputs/reference
policies: ${root}/policies/{experiment}/seed{seed}.pt
runs: ${root}/runs/{experiment}/seed{seed}
# report name -> name in the files (conf/experiment/*.yaml)
experiments:
  dqn: dqn
  ddpg: ddpg
  robust_ddpg: robust_ddpg
  td3: td3
  sac: sac
  robust_td3: robust_td3
  robust: robust          # the robust recipe (conf/experiment/robust.yaml): one policy for every condition
  sb3_sac: sb3_sac        # stable-baselines3's SAC with its defaults (python -m uav_torchrl.analysis.sb3_reference)
heuristic: true        # the hand-written controller (uav_torchrl.controllers) as the row `heuristic`
# The planner that knows the world (uav_torchrl.planners.MPPIPlanner) as the row `planner`: the
# task's ceiling. Its settings are PlannerConfig fields (chosen on validation worlds by
# python -m uav_torchrl.analysis.planner_compute); null: no planner row.
planner:
  samples: 64
  horizon: 40
  cost_to_go: grid
only: null             # a name or a list: evaluate these agents only (grid jobs)

out_dir: ${root}
cache_dir: ${root}/eval_cache      # one JSON per (unit, agent); shared by grid jobs (git-ignored)
report: true           # false: fly and cache only (a grid job); a later run gathers
force: false           # true: fly every unit again, even a cached one
parts: [table1, table2, sweeps, attacked]
threads: 1

world_seed: 100000     # world i of every evaluation is deployed from seed world_seed + i
noise_seed: 7          # seeds the motion disturbances (and the attack's perturbations)
world: null            # UAVWorldConfig overrides for every evaluation, e.g. world={num_threats: 30} (null: the paper world)
# The step runs eager: every unit is a new world config, and the compiled step would recompile
# for each (about 6 s a flight against well under 1 s eager). true: compile anyway.
compile_step: false

table1:
  worlds: 1000                      # the fresh exploiting evaluation
  learning_window: 500              # Table 1's learning stage: the last 500 learning episodes
  disturbance: [10.0, 10.0, 5.0]    # sigma_xdot, sigma_ydot (m/s), sigma_psidot (deg/s)

table2:
  start: [-10.0, 180.0]
  target: [-120.0, -120.0]
  num_threats: 24
  moving_fraction: 0.5
  layout_seed: 3
  disturbance: [0.0, 0.0, 0.0]
  snapshots_s: [5.0, 10.0]

sweeps:
  worlds: 1000
  points: [density, moving, noise]
  disturbance: [0.0, 0.0, 0.0]      # of the density and moving sweeps; noise sets sigma_x, sigma_y
  density:
    key: threat_density
    values: [0.1, 0.2, 0.3, 0.4, 0.5]
  moving:
    key: moving_fraction
    values: [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    world: {threat_speed_range: [5.0, 10.0]}
  noise:
    key: sigma_xy
    values: [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]

attacked:
  sigmas: [0.1, 0.25, 0.5]
  num_candidates: 5
  worlds: 1000
  disturbance: [0.0, 0.0, 0.0]
  heuristic_critic: robust_ddpg     # whose critic attacks the controller (it has none)

stats:
  confidence: 0.95
  bootstrap_reps: 2000

# Hydra's own logs (and submitit's job logs) stay out of out_dir.
hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/evaluate_multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
