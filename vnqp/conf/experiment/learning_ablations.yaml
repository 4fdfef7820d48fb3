# @package _global_
# Experiment 8 (beyond the paper), closed-loop side: evaluate checkpoints retrained by
# `vnqp-train -m experiment=learning_ablations_train ...` (pass eval.checkpoint=DIR or a
# comma list with -m). The analysis records the training run's overrides, dataset and
# validation metrics beside the closed-loop numbers.
eval:
  experiment: learning_ablations
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 4.0
  settle: 1.0
  commands: [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, 0.0]]
  plot_robots: 4
  log_every: 5
