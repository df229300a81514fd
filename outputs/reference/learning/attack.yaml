# Attack strength sigma_s (outputs/reference/LEARNING.md). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/attack.yaml --out outputs/reference/learning/attack --window 100
runs_root: outputs/reference/learning/runs
rows:
- name: rddpg_Fpen2
  factor: baseline
  setting: Robust-DDPG, never attacked within 400 episodes (A = 4000)
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.observation_encoding=relative trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds: [0]
- name: atkprobe_sig05
  factor: attack
  setting: 'Robust-DDPG, attack from episode 201, sigma_s 0.05'
  command: python -m uav_torchrl.train +experiment=robust_ddpg attack.attack_point=201 attack.sigma=0.05 trainer.learning_episodes=400 trainer.exploiting_episodes=300 seed=0
  seeds: [0]
- name: atkprobe_sig01
  factor: attack
  setting: 'Robust-DDPG, attack from episode 201, sigma_s 0.1'
  command: python -m uav_torchrl.train +experiment=robust_ddpg attack.attack_point=201 attack.sigma=0.1 trainer.learning_episodes=400 trainer.exploiting_episodes=300 seed=0
  seeds: [0]
- name: atkprobe_sig02
  factor: attack
  setting: 'Robust-DDPG, attack from episode 201, sigma_s 0.2'
  command: python -m uav_torchrl.train +experiment=robust_ddpg attack.attack_point=201 attack.sigma=0.2 trainer.learning_episodes=400 trainer.exploiting_episodes=300 seed=0
  seeds: [0]
- name: rddpg_sig05_protocol
  factor: attack
  setting: 'Robust-DDPG, the protocol with sigma_s 0.5 (the paper), attack from 4000; stopped at 4266 / 4380'
  command: python -m uav_torchrl.train +experiment=robust_ddpg attack.sigma=0.5 seed=SEED
  seeds: [0, 1]
