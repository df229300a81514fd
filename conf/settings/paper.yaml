# @package _global_
# The paper's literal values for the keys where the pipeline's defaults differ, shared by every
# algorithm: `python -m uav_torchrl.train +experiment=ddpg +settings=paper`. For the DDPG family
# (ddpg, td3, robust_ddpg, robust_td3) add `algo.exploration_noise=ou` for the paper's OU noise
# (ours: white Gaussian, sigma 0.1); SAC and DQN have no additive noise. With these values DDPG
# and Robust-DDPG do not learn the task in our discretisation (dt = 0.1 s):
# docs/modelling-choices.md and outputs/reference/LEARNING.md give the runs.
algo:
  target_update_interval: 200      # ours: 1 (the paper's tau = 0.01 after every gradient update)
  buffer_size: 10000               # ours: 1000000 (the paper's D = 10 k holds ~150 of our episodes)
env:
  world:
    observation_encoding: paper   # ours: relative (eq. (3) + the target's bearing and distance)
attack:
  sigma: 0.5                      # ours: 0.05 (normalised units; 0.5 makes every attacked episode crash)
