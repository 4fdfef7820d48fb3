# 0.1 s stance per pair: with a 0.2 s stance the optimal trajectory sinks to 0.14 m (README).
name: bound
cycle: 0.2
stance_fraction: 0.5
