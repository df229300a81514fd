# Root config of `python -m uav_torchrl.train`. The schema (every key, type and default) is
# uav_torchrl/pipeline/schema.py:TrainConfig; pick an experiment with +experiment=NAME.
defaults:
  - train_schema
  - algo: ddpg
  - _self_
  - override hydra/help: uav

hydra:
  run:
    dir: outputs/${experiment_name}/${now:%Y-%m-%d_%H-%M-%S-%f}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [resume]
