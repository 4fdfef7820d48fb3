# @package _global_
# Experiment 9 (a stand-in for the real robot): Gaussian noise on the state estimate
# [position m, angle rad, velocity m/s, rate rad/s] and estimate delay; tracking and falls.
# latency_buffer is fixed so every delay in the sweep has the same compiled loop.
eval:
  experiment: noise_latency
  checkpoint: auto
  sim: ${oc.env:VNQP_EXPERIMENT_SIM,centroidal}
  seconds: 3.0
  settle: 1.0
  commands: [[0.3, 0.0], [-0.3, 0.0], [0.0, 0.3], [0.0, 0.0]]
  controller:
    latency_buffer: 10
  plot_robots: 4
  log_every: 5
hydra:
  sweeper:
    params:
      gait: trot,bound
      eval.noise_std: "[0.0,0.0,0.0,0.0],[0.002,0.01,0.05,0.1],[0.005,0.03,0.1,0.3]"
      eval.latency: 0.0,0.01,0.02
