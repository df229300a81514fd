# @package algo
# TD3 (Fujimoto et al.): twin critics, target policy smoothing, TD3's delayed policy update.
name: td3
exploration_noise: gaussian
loss_function: l2
# keeps the tanh squashing out of saturation (docs/modelling-choices.md); 0 = paper
actor_logit_penalty: 0.01
