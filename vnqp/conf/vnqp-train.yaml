# vnqp-train: ValueNet training only. The main config (config.yaml) under the job name
# vnqp-train, so its run directories are outputs/vnqp-train/<overrides>/ (multiruns:
# multirun/vnqp-train/); `vnqp-train --help` prints the text below.
defaults:
  - config
  - _self_

hydra:
  job:
    name: vnqp-train
  help:
    header: |-
      vnqp-train: train the ValueNet on a dataset written by vnqp-datagen, then compare the
      QP forces of the learned and the true value; checkpoints/ and valuenet/ (learning
      curves) in outputs/vnqp-train/<overrides>/. Rerunning the same command resumes.

        vnqp-train "train_data='outputs/vnqp-datagen/data.num_long=256/dataset'" valuenet.epochs=64

      Main fields: train_data (the dataset directory, required), valuenet.epochs,
      valuenet.model.width / depth, valuenet.batch_size, valuenet.learning_rate,
      valuenet.symmetries ([auto]: also train on the mirrored / turned samples), seed.
