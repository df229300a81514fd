# @package _global_
# Paper baseline: plain DDPG, per-step updates, OU exploration.
defaults:
  - override /algo: ddpg
experiment_name: ddpg
