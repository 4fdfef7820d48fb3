# @package _global_
# Experiment 6, value prediction frequency (paper: bounding stable down to 62.5 Hz): the
# ValueNet every value_divisor-th step (500, 250, 125, 62.5, 31.25 Hz), QP at 500 Hz.
eval:
  experiment: prediction_rate
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 4.0
  settle: 1.0
  commands: [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, 0.0]]
  plot_robots: 4
  log_every: 5
hydra:
  sweeper:
    params:
      gait: trot,bound
      eval.controller.value_divisor: 1,2,4,8,16
