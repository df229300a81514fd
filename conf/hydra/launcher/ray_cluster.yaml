# Ray clusters (pip install -e '.[ray]'): `-m hydra/launcher=ray_cluster ...`, one Ray task per
# multirun job. Extends hydra-ray-launcher's `ray`. ray.init.address: null starts a local Ray
# instance; "auto" joins the cluster this machine belongs to (after `ray start --head` on the
# head node and `ray start --address=HEAD:6379` on the others).
defaults:
  - ray
ray:
  init:
    address: null
  remote:
    num_cpus: 1         # CPUs per job (the networks run on one torch thread)
