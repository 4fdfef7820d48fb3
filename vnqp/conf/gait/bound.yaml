# @package _global_
gait:
  name: bound
  # 0.1 s stance per pair: with a 0.2 s stance the optimal trajectory sinks to 0.14 m (README).
  cycle: 0.2  # stance fraction: GaitConfig's 0.5
# Bound's own OCP weights (OCPConfig's otherwise): pitch 10 (not 100) and angular
# velocity 0.01 (not 1), velocity 30 (not 10). With one pair in stance the ground force
# can only keep the pitch still by pushing the CoM back and forth; under the default weights
# the optimum does that (vx swings ±0.3 m/s each half cycle, RMSE 0.22 m/s, |fx|/fz up to
# 0.93, outside the friction cone) instead of letting the base pitch. These let it pitch
# ±0.11 rad with near-vertical forces: optimum velocity RMSE 0.02-0.06 m/s (README).
ocp:
  q: [0.0, 0.0, 1.0e4, 1.0e2, 1.0e1, 1.0e2, 3.0e1, 3.0e1, 1.0e2, 1.0e-2, 1.0e-2, 1.0e-2]
# The seed of the committed bound net's dataset (vnqp/assets/valuenet/README.md).
data:
  seed: 1
