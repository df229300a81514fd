# What makes a policy robust to the exploiting disturbances (outputs/reference/LEARNING.md,
# "Finding: robustness comes from learning in a disturbed world"). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/robustness.yaml --out outputs/reference/learning/robustness --window 100
# Re-flown: the exported policy on 500 fresh worlds (seed 10000), clean and disturbed
# (python -m uav_torchrl.analysis.reflight RUN_DIR --worlds 500 --seed 10000). The hit column
# of the disturbed-learning rows counts learning episodes flown in the disturbed world.
runs_root: outputs/reference/learning/runs
rows:
- name: rddpg_clean600
  factor: learning_world
  setting: 'robust_ddpg, defaults: clean learning, 600 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1, 2]
- name: rddpg_sig03_600
  factor: exploration
  setting: 'robust_ddpg, clean learning, Gaussian exploration sigma 0.3 (default 0.1), 600 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg exploration.gaussian_sigma=0.3 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0]
- name: rddpg_dist600
  factor: learning_world
  setting: 'robust_ddpg, learning disturbed as the exploiting stage (sigma 10 / 10 / 5 deg), 600 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1, 2]
- name: rddpg_dist15_600
  factor: learning_world
  setting: 'robust_ddpg, learning disturbed at 1.5 x the exploiting sigmas (15 / 15 / 7.5 deg), 600 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=15 env.world.sigma_ydot=15 env.world.sigma_psidot_deg=7.5 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1]
- name: rtd3_dist600
  factor: algorithm
  setting: 'robust_td3, learning disturbed (10 / 10 / 5 deg), 600 episodes'
  command: python -m uav_torchrl.train +experiment=robust_td3 env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1]
- name: ddpg_dist15_600
  factor: baseline
  setting: 'ddpg, learning disturbed at 1.5 x (15 / 15 / 7.5 deg), 600 episodes'
  command: python -m uav_torchrl.train +experiment=ddpg env.world.sigma_xdot=15 env.world.sigma_ydot=15 env.world.sigma_psidot_deg=7.5 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1]
- name: ddpg_dist15stop
  factor: baseline
  setting: 'ddpg, learning disturbed at 1.5 x, a protocol run stopped (SIGTERM) at learning episode 1469'
  command: python -m uav_torchrl.train +experiment=ddpg env.world.sigma_xdot=15 env.world.sigma_ydot=15 env.world.sigma_psidot_deg=7.5 seed=SEED  (stopped at episode 1469)
  seeds: [0]
