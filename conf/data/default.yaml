# Dataset generation (vnqp.data.DataConfig; its defaults are the only ones): small scale for
# a CPU, 16 long trajectories -> 2400 samples (trot), float64 solves, full value Hessian.
# Presets set only what they change (data/paper.yaml); `vnqp --cfg job` prints every value.
