# SLURM clusters (pip install -e '.[submitit]'): `-m hydra/launcher=slurm ...`, one SLURM array
# task per multirun job. Extends hydra-submitit-launcher's `submitit_slurm`; set the cluster's
# names on the command line, e.g. hydra.launcher.partition=cpu hydra.launcher.account=myproj.
defaults:
  - submitit_slurm
timeout_min: 720        # 7000 training episodes took about 2.5 h on one core (124 s / 100 episodes)
cpus_per_task: 2
mem_gb: 8
array_parallelism: 64
