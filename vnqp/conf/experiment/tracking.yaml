# @package _global_
# Experiment 1, velocity tracking (paper §"Velocity tracking"): forward/backward and lateral
# commands up to 0.6 m/s, one robot per command in one batch; tracking_rmse.png and
# velocity.png (commanded vs measured). `vnqp-eval -m experiment=tracking` runs both gaits.
# eval.sim: centroidal here (set VNQP_EXPERIMENT_SIM=mjx or eval.sim=mjx for Solo12 on MJX).
eval:
  experiment: tracking
  checkpoint: auto        # vnqp/assets/valuenet/<gait>
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 4.0
  settle: 1.0
  commands: [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [-0.6, 0.0], [0.0, 0.3], [0.0, -0.3],
             [0.0, 0.6]]
  plot_robots: 7
  log_every: 5
hydra:
  sweeper:
    params:
      gait: trot,bound
