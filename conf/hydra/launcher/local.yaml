# Local parallel multirun (pip install -e '.[joblib]'): `-m hydra/launcher=local ...`.
# Extends hydra-joblib-launcher's own config `joblib` (its schema checks every field); a file
# named like the plugin's config would shadow it (Hydra's deprecated automatic schema matching).
defaults:
  - joblib
n_jobs: 2               # concurrent jobs; -1: one per CPU
