# Replay size D over the paper's protocol (5000 learning + 2000 exploiting episodes), final
# defaults otherwise (outputs/reference/LEARNING.md, "Replay size"). Run from the repository root:
#   python -m uav_torchrl.analysis.ablation outputs/reference/learning/buffer.yaml --out outputs/reference/learning/buffer --window 500
runs_root: outputs/reference/learning/runs
rows:
- name: robust_ddpg_D10k
  factor: baseline
  setting: 'Robust-DDPG, D = 10 k (the paper)'
  command: python -m uav_torchrl.train +experiment=robust_ddpg algo.buffer_size=10000 seed=SEED
  dir: outputs/reference/learning/paper_buffer/runs/robust_ddpg/seed{seed}
  seeds: [0, 1, 2]
- name: rddpg_D1M_protocol
  factor: buffer
  setting: 'Robust-DDPG, D = 1 M'
  command: python -m uav_torchrl.train +experiment=robust_ddpg algo.buffer_size=1000000 seed=SEED
  seeds: [0, 1, 2]
- name: ddpg_D10k
  factor: baseline
  setting: 'DDPG, D = 10 k (the paper)'
  command: python -m uav_torchrl.train +experiment=ddpg algo.buffer_size=10000 seed=SEED
  dir: outputs/reference/learning/paper_buffer/runs/ddpg/seed{seed}
  seeds: [0]
- name: ddpg_D1M_protocol
  factor: buffer
  setting: 'DDPG, D = 1 M'
  command: python -m uav_torchrl.train +experiment=ddpg algo.buffer_size=1000000 seed=SEED
  seeds: [0]
- name: rddpg_D1M_dist_protocol
  factor: disturbed_training
  setting: 'Robust-DDPG, D = 1 M, learning stage with the motion disturbances on (sigma 10 / 10 / 5 deg)'
  command: python -m uav_torchrl.train +experiment=robust_ddpg algo.buffer_size=1000000 env.world.sigma_xdot=10 env.world.sigma_ydot=10 env.world.sigma_psidot_deg=5 seed=SEED
  seeds: [0]
- name: td3_D10k
  factor: baseline
  setting: 'TD3, D = 10 k (the paper)'
  command: python -m uav_torchrl.train +experiment=td3 algo.buffer_size=10000 seed=SEED
  dir: outputs/reference/learning/paper_buffer/runs/td3/seed{seed}
  seeds: [0]
- name: td3_D1M_protocol
  factor: buffer
  setting: 'TD3, D = 1 M'
  command: python -m uav_torchrl.train +experiment=td3 algo.buffer_size=1000000 seed=SEED
  seeds: [0]
- name: dqn_D10k
  factor: baseline
  setting: 'DQN, D = 10 k (the paper)'
  command: python -m uav_torchrl.train +experiment=dqn algo.buffer_size=10000 seed=SEED
  dir: outputs/reference/learning/paper_buffer/runs/dqn/seed{seed}
  seeds: [0]
- name: dqn_D1M_protocol
  factor: buffer
  setting: 'DQN, D = 1 M (the default)'
  command: python -m uav_torchrl.train +experiment=dqn seed=SEED
  dir: outputs/reference/runs/dqn/seed{seed}
  seeds: [0]
