# @package _global_
# Modern baseline: SAC with per-step updates.
defaults:
  - override /algo: sac
experiment_name: sac
