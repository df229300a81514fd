# @package algo
# TQC (Kuznetsov et al. 2020): SAC's tanh-Gaussian actor and learned temperature with an
# ensemble of distributional critics, each predicting return quantiles; the target pools every
# critic's atoms and drops the highest (TorchRL's TQCLoss).
name: tqc
exploration_noise: none
