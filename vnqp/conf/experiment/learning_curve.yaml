# @package _global_
# How much data does the method need? One main job per (gait, sampling scheme, dataset
# size); each run's own ValueNet closes the loop on Solo12 in MJX (7 commands, 10 s):
#   vnqp -m experiment=learning_curve                      # the whole grid (GPU)
#   vnqp -m experiment=learning_curve gait=trot data.num_long=16,64   # a part of it
#   python experiments/learning_curve.py multirun/vnqp     # table + plot of falls and RMSE
#                                                          # against the generation cost
# Sampling schemes: vnqp/conf/sampling/ (on the long optimum or off it; from every knot or from
# every 5th).
eval_seconds: 0.0
eval_exact_seconds: 0.0
mjx_seconds: 10.0
reference_gaits: []
commands: [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [-0.6, 0.0], [0.0, 0.3], [0.0, -0.3],
           [0.0, 0.6]]
data:
  shard_long: 256
# The curve measures the data alone: no symmetric copies (docs/results.md, "Symmetries",
# adds them on the same datasets)
valuenet:
  symmetries: []
hydra:
  sweeper:
    params:
      gait: trot,bound
      sampling: on_optimum,on_optimum_sparse,off_optimum,off_optimum_sparse
      data.num_long: 16,64,256,1024,2048
