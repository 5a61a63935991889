# Parallel jobs on this machine with joblib: hydra/launcher=local (or hydra/launcher=joblib).
# Keep n_jobs * threads <= cores.
defaults:
  - joblib
n_jobs: 2
