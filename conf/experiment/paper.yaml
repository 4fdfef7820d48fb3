# @package _global_
# Paper-scale run for one GPU.
defaults:
  - override /data: paper
