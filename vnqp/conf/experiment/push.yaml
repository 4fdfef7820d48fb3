# @package _global_
# Experiment 2, push robustness (paper §"Robustness to external disturbances"): each robot
# of one batch gaits in place and is pushed once on the base, impulses × 8 directions
# (eval.push_grid); push_success.png: success rate (not fallen) vs impulse.
eval:
  experiment: push
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 3.0
  settle: 0.5
  commands: [[0.0, 0.0]]
  push_grid:
    impulses: [0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0]  # [N s], 0: unpushed; 1 N s ~ 0.4 m/s
    directions: 8
    time: 1.0
    duration: 0.1
  plot_robots: 56          # every robot's log (decimated) for the recovery test
  log_every: 10
hydra:
  sweeper:
    params:
      gait: trot,bound
