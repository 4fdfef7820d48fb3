# @package _global_
# On the long optimum as sampling=on_optimum, from every 5th knot only: a fifth of the
# short solves per long trajectory, so the same solves cover more commands and initial
# states (the long solves then cost as much as the short ones).
data:
  knot_stride: 5
  perturb_pos: 0.0
  perturb_angle: 0.0
  perturb_vel: 0.0
  perturb_omega: 0.0
