# @package _global_
# Experiment 8 (beyond the paper), training side: retrain the ValueNet with one learning
# choice changed, for `vnqp-train -m experiment=learning_ablations_train train_data=DIR[,DIR2]`
# (DIR: a dataset from vnqp-datagen; a Gauss-Newton one from `vnqp-datagen
# data.hessian=gauss_newton`). Grid: target normalisation on/off × φ with/without foot
# positions. Then judge each in closed loop with
# `vnqp-eval -m experiment=learning_ablations eval.checkpoint=RUN1/checkpoints,RUN2/...`.
# Reduced (g, V^vv) vs the full (V^x, V^xx) targets: `vnqp-train -m
# experiment=learning_ablations_train valuenet.model.targets=velocity,full train_data=DIR`
# with DIR from `vnqp-datagen data.store_expansion=true` (the full targets need it).
valuenet:
  epochs: 256
  log_every: 64
hydra:
  sweeper:
    params:
      valuenet.model.normalize_targets: true,false
      valuenet.model.drop_foot_positions: false,true
