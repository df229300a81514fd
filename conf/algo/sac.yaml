# @package algo
# SAC (Haarnoja et al.): tanh-Gaussian actor, twin critics, learned temperature.
name: sac
exploration_noise: none
loss_function: l2
