# @package _global_
# The robust recipe: TD3 learning in randomised, disturbed worlds under the fast preset, with a
# longer horizon, 3-step TD targets, a LayerNorm critic and four observation frames. Each
# ingredient was chosen by the ablation of outputs/reference/LEARNING.md ("A robust recipe":
# outputs/reference/recipe/recipe.md, 3 seeds a row, 6 for the frame count, flown on validation
# worlds only). One policy for every condition of the report:
#   python -m uav_torchrl.train +experiment=robust seed=0
defaults:
  - /settings@_global_: [fast, randomised_worlds, disturbed_learning]
  - override /algo: td3
experiment_name: robust
algo:
  gamma: 0.97              # 0.9 (the paper's) -> 0.97: disturbed 93.4 -> 94.3 %, clean 97.5 -> 97.7 %
  n_steps: 3               # 3-step targets: density 0.5 50.9 -> 54.1 %, disturbed 94.9 -> 96.3 %
network:
  critic_layer_norm: true  # LayerNorm in the critic: every condition up, density 0.5 most (recipe.md)
env:
  world:
    observation_history: 4   # the current frame and the three before it; 3 -> 4 frames: density 0.5 53.4 -> 57.5 % (6 seeds)
trainer:
  max_frames: 250000       # the ablation's budget; the validation curves are flat after ~150 k frames
  learning_episodes: 100000  # the frame budget ends the learning stage
  exploiting_episodes: 2000  # the paper's exploiting stage (sigma 10 / 10 m/s, 5 deg/s), deterministic
