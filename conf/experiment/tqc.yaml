# @package _global_
# Modern baseline: TQC (distributional critics) with per-step updates.
defaults:
  - override /algo: tqc
experiment_name: tqc
