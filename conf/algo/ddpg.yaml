# @package algo
# DDPG (Lillicrap et al.): deterministic actor, Q(s, a) critic, additive action noise
# (white Gaussian by default; the paper's OU with exploration_noise=ou).
name: ddpg
exploration_noise: gaussian
# keeps the tanh squashing out of saturation (docs/modelling-choices.md); 0 = paper
actor_logit_penalty: 0.01
