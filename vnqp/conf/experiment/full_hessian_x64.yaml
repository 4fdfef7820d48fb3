# @package _global_
# Float64 solves with the full value Hessian (what the dataset records).
defaults:
  - override /ocp: default
x64: true
ocp:
  hessian: full
  tolerance: 1.0e-10
