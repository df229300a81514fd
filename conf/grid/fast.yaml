# @package _global_
# The protocol grid with the fast preset: 6 experiments x 3 seeds, 2 runs at a time.
# On the local joblib launcher (pip install -e '.[joblib]'):
#   python -m uav_torchrl.train -m +grid=fast
# then re-fly, collect and tabulate every finished run of the sweep in one command:
#   python -m uav_torchrl.analysis.protocol gather outputs/multirun/<stamp> --dest outputs/reference/fast
# Each run is the paper's protocol (5000 learning + 2000 exploiting episodes) under
# +settings=fast; add +settings=disturbed_learning to the sweep for the disturbed-learning world.
defaults:
  - /settings@_global_: fast
  - override /hydra/launcher: local

hydra:
  sweeper:
    params:
      +experiment: dqn,ddpg,robust_ddpg,td3,robust_td3,sac
      seed: 0,1,2
