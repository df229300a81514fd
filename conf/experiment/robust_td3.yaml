# @package _global_
# TD3 with the paper's three tricks.
defaults:
  - override /algo: td3
experiment_name: robust_td3
tricks: {delayed_learning: true, adversarial_attack: true, mixed_exploration: true}
