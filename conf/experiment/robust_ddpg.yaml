# @package _global_
# Robust-DDPG (Algorithm 4): DDPG + delayed learning + adversarial attack + mixed exploration.
defaults:
  - override /algo: ddpg
experiment_name: robust_ddpg
tricks:
  delayed_learning: true
  adversarial_attack: true
  mixed_exploration: true
