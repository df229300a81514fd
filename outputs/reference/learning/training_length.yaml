# Robustness to the exploiting disturbances against training length and training world
# (outputs/reference/LEARNING.md, "Finding: training length"). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/training_length.yaml --out outputs/reference/learning/training_length --window 100
# Re-flown: the exported policy on 500 fresh worlds (seed 10000), clean and disturbed
# (python -m uav_torchrl.analysis.reflight RUN_DIR --worlds 500 --seed 10000).
runs_root: outputs/reference/learning/runs
rows:
- name: rddpg_clean600
  factor: length
  setting: 'robust_ddpg, defaults (clean learning), 600 learning episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1, 2]
- name: rddpg_D1M_protocol
  factor: length
  setting: 'robust_ddpg, defaults (clean learning), the protocol: 5000 + 2000 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg seed=SEED
  seeds: [0, 1, 2]
- name: rddpg_dist600
  factor: length
  setting: 'robust_ddpg, learning disturbed (sigma 10 / 10 / 5 deg), 600 learning episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 trainer.learning_episodes=600 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1, 2]
- name: rddpg_diststop
  factor: length
  setting: 'robust_ddpg, learning disturbed, a protocol run stopped (SIGTERM) at learning episode 548'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 seed=SEED  (stopped at episode 548)
  seeds: [1]
- name: rddpg_D1M_dist_protocol
  factor: length
  setting: 'robust_ddpg, learning disturbed, the protocol: 5000 + 2000 episodes'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 seed=SEED
  seeds: [0]
- name: sac_stop
  factor: stopped
  setting: 'sac, defaults, a protocol run stopped (SIGTERM) at learning episode 325'
  command: python -m uav_torchrl.train +experiment=sac seed=SEED  (stopped at episode 325)
  seeds: [0]
- name: dqn_stop
  factor: stopped
  setting: 'dqn, defaults, a protocol run stopped (SIGTERM) at learning episode 1406'
  command: python -m uav_torchrl.train +experiment=dqn seed=SEED  (stopped at episode 1406)
  seeds: [2]
- name: rddpg_snapclean
  factor: snapshots
  setting: 'robust_ddpg, clean learning, 2000 learning episodes, policy snapshots every 250 (snapshots/*.reflight.json)'
  command: python -m uav_torchrl.train +experiment=robust_ddpg trainer.learning_episodes=2000 trainer.exploiting_episodes=0 trainer.snapshot_every=250 seed=SEED
  seeds: [0]
- name: rddpg_snapdist
  factor: snapshots
  setting: 'robust_ddpg, learning disturbed, 2000 learning episodes, policy snapshots every 250 (snapshots/*.reflight.json)'
  command: python -m uav_torchrl.train +experiment=robust_ddpg env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 trainer.learning_episodes=2000 trainer.exploiting_episodes=0 trainer.snapshot_every=250 seed=SEED
  seeds: [0]
