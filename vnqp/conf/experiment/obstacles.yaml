# @package _global_
# Experiment 3, obstacles (paper: 2.5 cm high obstacles in the path): walking at 0.2-0.4 m/s
# over a box across the path; success rate vs obstacle height 1-4 cm. MJX only (the
# centroidal model has no terrain).
eval:
  experiment: obstacles
  checkpoint: auto
  sim: mjx
  seconds: 4.0
  settle: 0.5
  commands: [[0.2, 0.0], [0.25, 0.0], [0.3, 0.0], [0.35, 0.0], [0.4, 0.0]]  # one robot each
  obstacle_height: 0.025
  obstacle_distance: 0.3
  log_every: 10
hydra:
  sweeper:
    params:
      gait: trot,bound
      eval.obstacle_height: 0.01,0.02,0.025,0.03,0.04
