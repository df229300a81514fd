# @package algo
# TD3 (Fujimoto et al.): twin critics, target policy smoothing, TD3's delayed policy update.
name: td3
exploration_noise: ou
loss_function: l2
