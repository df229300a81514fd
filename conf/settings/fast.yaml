# @package _global_
# Fast training: many worlds per collector step and fewer, larger updates. Composes with every
# experiment and with the disturbed-learning world:
#   python -m uav_torchrl.train +experiment=td3 +settings=fast
#   python -m uav_torchrl.train +experiment=robust_ddpg '+settings=[fast,disturbed_learning]'
# Algorithm 1 keeps its meaning (updates are scheduled when episodes end, utd_ratio per step),
# the attack perturbs every world in one batched pass, and the epsilon schedule counts the
# frames of all worlds. Every value is the row of docs/fast-training.md that chose it.
env:
  batch_size: 32
trainer:
  utd_ratio: 0.25
  eval_every_frames: 10000
  checkpoint_every: 1000
