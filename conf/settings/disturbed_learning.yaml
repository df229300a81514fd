# @package _global_
# Learning with motion disturbances: a deviation from the paper's protocol, which learns in a
# clean world and adds sigma = 10 / 10 / 5 deg/s in the exploiting stage only. Here the
# learning world is disturbed at 1.5 x those sigmas; the exploiting stage keeps the paper's
# (trainer.exploit_sigma_*). `python -m uav_torchrl.train +experiment=robust_ddpg
# +settings=disturbed_learning`. The learning-stage hit rate is then measured in the disturbed
# world and is not the paper's learning-stage figure. Evidence and the runs:
# outputs/reference/LEARNING.md, "Robustness: where it comes from".
env:
  world:
    sigma_xdot: 15.0         # m/s, on the UAV's x velocity, held over each 0.1 s step
    sigma_ydot: 15.0         # m/s
    sigma_psidot_deg: 7.5    # deg/s, on the heading rate
