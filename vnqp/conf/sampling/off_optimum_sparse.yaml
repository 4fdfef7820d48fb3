# @package _global_
# Off the optimum as sampling=off_optimum, from every 5th knot only: a fifth of the short
# solves per long trajectory, so the same solves cover five times as many commands and
# initial states (raise data.num_long by 5 for the cost of off_optimum).
data:
  knot_stride: 5
  perturb_pos: 0.01
  perturb_angle: 0.05
  perturb_vel: 0.15
  perturb_omega: 0.25
