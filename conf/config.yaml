# vnqp main job. Compose with overrides, e.g. `vnqp gait=bound ocp.hessian=full`;
# sweeps with `vnqp -m gait=trot,bound`. `vnqp --cfg job` prints the resolved config.
defaults:
  - config_schema
  - _self_
  - gait: trot
  - ocp: default
  - experiment: null

seed: 0
commands: [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [0.0, 0.3]]
x64: false

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${hydra.job.override_dirname}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
