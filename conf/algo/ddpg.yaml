# @package algo
# DDPG (Lillicrap et al.): deterministic actor, Q(s, a) critic, additive action noise
# (white Gaussian by default; the paper's OU with exploration_noise=ou).
name: ddpg
exploration_noise: gaussian
