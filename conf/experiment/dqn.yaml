# @package _global_
# Paper baseline: DQN at a constant 20 m/s, roll commands {-1, 0, 1} (Section 4.2).
defaults:
  - override /algo: dqn
experiment_name: dqn
env:
  world:
    discrete_actions: true
    discrete_speed: 20.0
