# @package _global_
# Learning in randomised worlds: each training world draws its threat density ~ U(0.1, 0.5)
# (17 to 113 threats; the paper's 24 threats cover ~0.14) and its moving share ~ U(0, 1). A
# deviation from the paper, which learns in one fixed world; the validation flights and the
# exported policy's evaluation world stay the fixed world (UAVWorldConfig.without_randomisation).
#   python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds]'
# Evidence: outputs/reference/LEARNING.md, "A robust recipe".
env:
  world:
    threat_density_range: [0.1, 0.5]
    moving_fraction_range: [0.0, 1.0]
    # 113 threat slots: compiling the step takes ~95 s for ~10 us a frame (30 -> 20 us at
    # B = 256), a loss over a 3-minute run
    compile_step: false
