# @package _global_
# Experiment 5, necessity of the QP constraints (paper §"Necessity for QP constraints"):
# friction / unilateral / fz bounds on vs off; min Fz, negative-Fz and friction-cone
# violation fractions over stance foot-steps, slip (MJX) and falls.
eval:
  experiment: constraints
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 4.0
  settle: 1.0
  commands: [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, 0.0]]
  plot_robots: 4
  log_every: 1
hydra:
  sweeper:
    params:
      gait: trot,bound
      eval.controller.constrained: true,false
