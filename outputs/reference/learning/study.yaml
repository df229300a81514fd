# Ablation study of the paper's values (outputs/reference/LEARNING.md). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/study.yaml --out outputs/reference/learning --window 100
runs_root: outputs/reference/learning/runs
rows:
- name: ddpg_paper
  factor: baseline
  setting: 'paper: eq. (3), OU(θ 0.15, σ 0.4, dt 1), K 200, τ 0.01, γ 0.9 (stopped at 232 ep.)'
  command: python -m uav_torchrl.train +experiment=ddpg +settings=paper algo.exploration_noise=ou algo.actor_logit_penalty=0 trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
- name: ddpg_oudt01
  factor: noise
  setting: paper + OU dt 0.01 (stopped at 235)
  command: paper + exploration.ou_dt=0.01
  seeds:
  - 0
- name: ddpg_g099
  factor: gamma
  setting: paper + γ 0.99 (stopped at 159)
  command: paper + algo.gamma=0.99
  seeds:
  - 0
- name: ddpg_tgt
  factor: target
  setting: paper + K 1, τ 0.005 (stopped at 67)
  command: paper + algo.target_update_interval=1 algo.tau=0.005
  seeds:
  - 0
- name: ddpg_ts
  factor: timescale
  setting: 'paper, every time constant ×dt/1 s: γ 0.9895, OU dt 0.001, ε rate ×0.1, D 100 k (stopped at 170)'
  command: paper + algo.gamma=0.98952 exploration.ou_dt=0.001 exploration.eps_lr=1e-5 algo.buffer_size=100000
  seeds:
  - 0
- name: ddpg_rel
  factor: encoding
  setting: paper + relative observation
  command: paper + env.world.observation_encoding=relative
  seeds:
  - 0
- name: ddpg_c2
  factor: encoding
  setting: γ 0.99, white σ 0.1, K 1 τ 0.005, eq. (3) (stopped at 253)
  command: paper + algo.gamma=0.99 algo.exploration_noise=gaussian algo.target_update_interval=1 algo.tau=0.005
  seeds:
  - 0
- name: ddpg_c2rel
  factor: gamma
  setting: γ 0.99, white σ 0.1, K 1 τ 0.005, relative
  command: same + env.world.observation_encoding=relative
  seeds:
  - 0
- name: ddpg_B
  factor: gamma
  setting: B = γ 0.9, white σ 0.1, K 1 τ 0.005, relative
  command: paper + env.world.observation_encoding=relative algo.exploration_noise=gaussian algo.target_update_interval=1 algo.tau=0.005
  seeds:
  - 0
  - 1
- name: ddpg_B_tgt
  factor: target
  setting: B with K 200 τ 0.01 (stopped at 275)
  command: B + algo.target_update_interval=200 algo.tau=0.01
  seeds:
  - 0
- name: ddpg_F
  factor: target
  setting: F = B with τ 0.01 (the paper's τ, K 1)
  command: B + algo.tau=0.01
  seeds:
  - 0
- name: ddpg_B_ou
  factor: noise
  setting: B with the paper's OU noise
  command: B + algo.exploration_noise=ou
  seeds:
  - 0
- name: ddpg_B_eq3
  factor: encoding
  setting: B with eq. (3) only
  command: B + env.world.observation_encoding=paper
  seeds:
  - 0
- name: rddpg_B
  factor: saturation
  setting: 'Robust-DDPG, B (stopped at 112: actor saturated at a_v = 1)'
  command: python -m uav_torchrl.train +experiment=robust_ddpg ... B
  seeds:
  - 0
- name: rddpg_F
  factor: saturation
  setting: Robust-DDPG, F, no penalty
  command: robust_ddpg + F
  seeds:
  - 0
- name: rddpg_Fpen2
  factor: saturation
  setting: Robust-DDPG, F + pre-tanh penalty 0.01 (= the defaults)
  command: python -m uav_torchrl.train +experiment=robust_ddpg trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
