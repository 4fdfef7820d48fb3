# @package _global_
# Robustness (issue 34): every robot of one MJX batch on its own randomised plant
# (vnqp/conf/eval/scenario/robustness.yaml: friction, payload, actuator strength, contact
# compliance, joint damping, armature, latency, one push, a command), 10 s each. Writes the
# per-robot draw with its fall and RMSE (robustness.csv), success per bin of every factor
# (metrics.json experiment.by_factor, the log's table) and robustness.png. The CPU default
# is 16 robots; on a GPU: eval.scenario.robots=4096. `vnqp-eval -m experiment=robustness`
# runs both gaits on both robots (the committed nets of each).
defaults:
  - override /eval/scenario: robustness
eval:
  experiment: robustness
  checkpoint: auto
  sim: mjx
  seconds: 10.0
  settle: 1.0
  commands: [[0.0, 0.0]]
  plot_robots: 4
  log_every: 50
hydra:
  sweeper:
    params:
      gait: trot,bound
      robot: solo12,go2
