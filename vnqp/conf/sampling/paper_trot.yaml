# @package _global_
# The committed trot net's sampling (experiment=paper picks paper_<gait>): on the optimum.
defaults:
  - on_optimum
