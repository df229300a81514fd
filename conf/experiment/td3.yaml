# @package _global_
# Modern baseline: TD3 with OU exploration and per-step updates.
defaults:
  - override /algo: td3
experiment_name: td3
