# @package algo
# DQN (Mnih et al.): Q-network over roll commands {-1, 0, 1} at a constant 20 m/s, with the
# paper's descending epsilon-greedy exploration.
name: dqn
exploration_noise: none
epsilon_greedy: true
