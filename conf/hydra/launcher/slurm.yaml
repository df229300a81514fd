# SLURM clusters (pip install -e '.[submitit]'): `-m hydra/launcher=slurm ...`, one SLURM array
# task per multirun job. Extends hydra-submitit-launcher's `submitit_slurm`; set the cluster's
# names on the command line, e.g. hydra.launcher.partition=cpu hydra.launcher.account=myproj.
defaults:
  - submitit_slurm
timeout_min: 720        # a 7000-episode training run takes 2-3 h on one core
cpus_per_task: 2
mem_gb: 8
signal_delay_s: 120     # SIGUSR2 this long before the time limit
max_num_timeout: 3      # resubmit a timed-out job this many times (training resumes: resume=)
array_parallelism: 64
