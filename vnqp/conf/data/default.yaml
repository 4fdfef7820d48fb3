# Dataset generation (vnqp.data.DataConfig; its defaults are the only ones): small scale for
# a CPU, 96 long trajectories, short problems from every 5th knot and off the long optimum
# -> about 2850 trot samples, float64 solves, full value Hessian (the learning curve's
# choice, docs/results.md "How much data"). Presets set only what they change
# (data/paper.yaml, vnqp/conf/sampling/); `vnqp --cfg job` prints every value.
