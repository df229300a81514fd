# Baselines with the same settings (outputs/reference/LEARNING.md). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/baselines.yaml --out outputs/reference/learning/baselines --window 100
runs_root: outputs/reference/learning/runs
rows:
- name: ddpg_F
  factor: baselines
  setting: DDPG
  command: python -m uav_torchrl.train +experiment=ddpg env.world.observation_encoding=relative algo.actor_logit_penalty=0 trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
- name: rddpg_Fpen2
  factor: baselines
  setting: Robust-DDPG
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.observation_encoding=relative trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
- name: td3_D
  factor: baselines
  setting: TD3
  command: python -m uav_torchrl.train +experiment=td3 env.world.observation_encoding=relative trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
- name: sac_D
  factor: baselines
  setting: SAC
  command: python -m uav_torchrl.train +experiment=sac env.world.observation_encoding=relative trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
- name: dqn_Drel
  factor: baselines
  setting: DQN
  command: python -m uav_torchrl.train +experiment=dqn env.world.observation_encoding=relative trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds:
  - 0
