# @package _global_
# Fast training: many worlds per collector step and fewer updates at a higher learning rate.
# Composes with every experiment and with the disturbed-learning world:
#   python -m uav_torchrl.train +experiment=td3 +settings=fast
#   python -m uav_torchrl.train +experiment=robust_ddpg '+settings=[fast,disturbed_learning]'
# Algorithm 1 keeps its meaning (updates are scheduled when episodes end, utd_ratio per step),
# the attack perturbs every world in one batched pass, and the epsilon schedule counts the
# frames of all worlds. Each value is chosen by a measured row of docs/fast-training.md.
env:
  batch_size: 256          # worlds per collector step (collection 0.02 ms a frame for td3)
algo:
  actor_lr: 3.0e-4         # 1e-4 (the paper's) learns too slowly with few updates per frame
  critic_lr: 3.0e-4
trainer:
  utd_ratio: 0.0625        # one update of 256 transitions per 16 frames (16 samples / frame)
  eval_every_frames: 50000 # 7-12 evaluations over the paper's protocol, ~1 s each
  checkpoint_every: 1000   # episodes; a checkpoint writes only the replay rows added since the last (run_dir/replay/)
