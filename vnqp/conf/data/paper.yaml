# Paper scale (GPU): 2048 long trajectories -> about 307000 samples (trot).
defaults:
  - default
num_long: 2048
shard_long: 2048  # one shard (as the committed nets were made; shards never change the samples)
cold_start_probe: 16  # also measure what the warm start saves (16 short problems solved cold)
