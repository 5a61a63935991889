# Parallel jobs on this machine with joblib: hydra/launcher=local (or hydra/launcher=joblib).
# With threads=0 (the default) each job takes max(1, cores // n_jobs) threads; an explicit
# threads should keep n_jobs * threads <= cores.
defaults:
  - joblib
n_jobs: 2
