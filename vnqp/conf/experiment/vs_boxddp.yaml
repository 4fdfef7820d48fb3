# @package _global_
# Experiment 7 (beyond the paper): the learned one-step QP vs receding-horizon BoxDDP
# (eval.ddp_iterations per solve, warm-started) feeding the same QP; tracking and the
# compute time per control step of the compiled loop (eval.timing_repeats warm reruns).
eval:
  experiment: vs_boxddp
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 1.0
  settle: 0.5
  commands: [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3]]
  ddp_iterations: 10
  timing_repeats: 1
  plot_robots: 3
  log_every: 5
hydra:
  sweeper:
    params:
      gait: trot,bound
      eval.source: valuenet,boxddp
