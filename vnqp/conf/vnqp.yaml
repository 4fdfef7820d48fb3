# vnqp: the main job. The main config (config.yaml) under the job name
# vnqp, so its run directories are outputs/vnqp/<overrides>/ (multiruns:
# multirun/vnqp/); `vnqp --help` prints the text below.
defaults:
  - config
  - _self_

hydra:
  job:
    name: vnqp
  help:
    header: |-
      vnqp: the whole pipeline in one run, on the default (CPU-sized) config: BoxDDP demo
      solves -> dataset -> ValueNet training -> QP-force check -> the closed loop on the
      centroidal model -> the robot on MJX with the net it has just trained (and the committed
      nets of reference_gaits). Writes metrics.json, plots, dataset/ and checkpoints/ into
      outputs/vnqp/<overrides>/; rerunning the same command resumes. 11-15 min on 2 CPU cores.

        vnqp gait=bound                 the bound gait
        vnqp robot=go2                  Unitree Go2 instead of Solo12
        vnqp -m gait=trot,bound         a sweep: one run directory each, under multirun/vnqp/
        vnqp --cfg job                  the resolved config (checked: a bad value names its field)

      Main fields: gait.* (name, cycle), ocp.* (the BoxDDP problem), data.* (the dataset:
      num_long, sampling), valuenet.* (model, epochs), commands (the demo solves' [vx, vy]),
      eval_seconds / eval_exact_seconds (the centroidal loops: ValueNet, BoxDDP; 0: skip),
      mjx_seconds (MJX, 0: skip), reference_gaits (committed nets evaluated beside), seed, x64.
