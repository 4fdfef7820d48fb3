# @package _global_
# Short problems start off the long optimum: x_long[t] plus a uniform offset within half
# the initial-state ranges (data.init_*), covering the states a closed loop visits next to
# it. The committed bound net's sampling (vnqp/conf/gait/bound.yaml sets the same).
data:
  knot_stride: 1
  perturb_pos: 0.01
  perturb_angle: 0.05
  perturb_vel: 0.15
  perturb_omega: 0.25
