# @package _global_
# Experiment 4, smoothness of the force profile (paper's force figure): commanded force per
# foot over the first second of bounding at 0.3 m/s (force_profile.png) and mean |ΔF| per
# control step (with and without the steps where a foot's contact switches).
defaults:
  - override /gait: bound
eval:
  experiment: force_smoothness
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 2.0
  settle: 0.5
  commands: [[0.3, 0.0]]
  plot_robots: 1
  log_every: 1
hydra:
  sweeper:
    params:
      gait: bound,trot
