# @package algo
# DDPG (Lillicrap et al.): deterministic actor, Q(s, a) critic, OU exploration.
name: ddpg
exploration_noise: ou
