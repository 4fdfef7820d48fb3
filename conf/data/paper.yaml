# Paper scale (GPU): 2048 long trajectories -> about 307000 samples (trot).
defaults:
  - default
num_long: 2048
shard_long: 512
