# vnqp-datagen: dataset generation only. The main config (config.yaml) under the job name
# vnqp-datagen, so its run directories are outputs/vnqp-datagen/<overrides>/ (multiruns:
# multirun/vnqp-datagen/); `vnqp-datagen --help` prints the text below.
defaults:
  - config
  - _self_

hydra:
  job:
    name: vnqp-datagen
  help:
    header: |-
      vnqp-datagen: generate a BoxDDP dataset into outputs/vnqp-datagen/<overrides>/dataset
      (shards checksummed; rerunning the same command resumes), then print the vnqp-train
      command that trains on it.

        vnqp-datagen data.num_long=256
        vnqp-train "train_data='outputs/vnqp-datagen/data.num_long=256/dataset'"

      Main fields: data.num_long (long trajectories, one command each), data.v_max (largest
      command, m/s), data.knot_stride / data.knot_stagger (which knots start short problems),
      data.perturb_* (starts off the optimum), data.hessian, gait.*, ocp.*, sampling=<scheme>
      (a preset: on or off the optimum, sparse or dense).
