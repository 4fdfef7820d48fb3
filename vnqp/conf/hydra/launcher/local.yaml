# Parallel runs on this machine through joblib: `vnqp -m hydra/launcher=local gait=trot,bound`.
# Each run is its own process; JAX preallocates 75% of GPU memory per process, so on a GPU
# run one job at a time (n_jobs=1; it still uses every local GPU), or several with
# XLA_PYTHON_CLIENT_MEM_FRACTION set in the shell (docs/sweeps.md, "Scaling").
defaults:
  - joblib

n_jobs: 2
