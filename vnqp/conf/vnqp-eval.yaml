# vnqp-eval: the closed loop of a net or of BoxDDP. The main config (config.yaml) under the job name
# vnqp-eval, so its run directories are outputs/vnqp-eval/<overrides>/ (multiruns:
# multirun/vnqp-eval/); `vnqp-eval --help` prints the text below.
defaults:
  - config
  - _self_

hydra:
  job:
    name: vnqp-eval
  help:
    header: |-
      vnqp-eval: a closed-loop scenario: a ValueNet (or receding-horizon BoxDDP) feeds the force QP
      that drives the centroidal model or the robot in MJX, N robots in one batch. Writes
      metrics.json, velocity.png and forces.png into outputs/vnqp-eval/<overrides>/ and prints a
      table per robot (velocity RMSE, falls, QP failures, ...).

        vnqp-eval eval.checkpoint=auto eval.seconds=1        the committed trot net, 1 s
        vnqp-eval gait=bound eval.sim=mjx eval.checkpoint=auto 'eval.commands=[[0.3,0.0]]'
        vnqp-eval -m experiment=tracking                     one of the paper's experiments

      Main fields: eval.checkpoint (auto: the gait's committed net; or <run dir>/checkpoints),
      eval.source (valuenet | boxddp), eval.sim (centroidal | mjx), eval.commands ([vx, vy] per
      robot, |v| <= 0.6 m/s), eval.seconds, eval.settle (s before the RMSE counts),
      eval.num_robots, eval.pushes, eval.noise_std, eval.latency, eval.controller.* (rates, QP
      solver, gains), eval.experiment; experiment=<name> selects a paper experiment preset.
