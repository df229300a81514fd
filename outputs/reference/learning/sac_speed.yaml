# Our SAC against stable-baselines3's SAC with its defaults, same world (relative observation)
# (outputs/reference/LEARNING.md). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/sac_speed.yaml --out outputs/reference/learning/sac_speed --window 100
runs_root: outputs/reference/learning/runs
rows:
- name: sb3_sac
  factor: baseline
  setting: 'stable-baselines3 2.9.2 SAC, its defaults (gamma 0.99, lr 3e-4, buffer 1M, tau 0.005, 100 warm-up, 256x256)'
  command: python -m uav_torchrl.analysis.sb3_reference --out DIR --steps STEPS --seed SEED --observation-encoding relative  (seed 0 80000 steps, seeds 1-5 30000)
  seeds: [0, 1, 2, 3, 4, 5]
- name: sac_D
  factor: sac
  setting: 'ours: sac with the defaults (the paper''s gamma 0.9, lr 1e-4, D 10k, tau 0.01; 100x100)'
  command: python -m uav_torchrl.train +experiment=sac trainer.learning_episodes=400 trainer.exploiting_episodes=0 seed=0
  seeds: [0]
- name: sacprobe_sb3hp
  factor: sac
  setting: 'ours: sac with SB3''s hyper-parameters (100x100 networks)'
  command: python -m uav_torchrl.train +experiment=sac algo.gamma=0.99 algo.tau=0.005 algo.target_update_interval=1 algo.buffer_size=1000000 algo.actor_lr=3e-4 algo.critic_lr=3e-4 algo.learning_starts=100 trainer.learning_episodes=300 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0]
- name: sacprobe_sb3net
  factor: sac
  setting: 'ours: sac with SB3''s hyper-parameters, 100 warm-up steps and 256x256 networks'
  command: python -m uav_torchrl.train +experiment=sac algo.gamma=0.99 algo.tau=0.005 algo.target_update_interval=1 algo.buffer_size=1000000 algo.actor_lr=3e-4 algo.critic_lr=3e-4 algo.learning_starts=100 network.hidden=[256,256] trainer.learning_episodes=300 trainer.exploiting_episodes=0 seed=SEED
  seeds: [0, 1, 2, 3, 4]
