# @package _global_
# Short problems start on the long optimum, one from every knot of its first
# data.sample_cycles (the paper's sampling).
data:
  knot_stride: 1
  perturb_pos: 0.0
  perturb_angle: 0.0
  perturb_vel: 0.0
  perturb_omega: 0.0
