# @package _global_
# Paper-scale run for one GPU: 2048 long trajectories (about 307000 trot samples) sampled as
# the committed net of the gait was (`vnqp experiment=paper gait=bound` rebuilds it), the
# paper's training schedule (256 epochs, batch 128), then 10 s of closed loop per command
# (forward/backward/lateral up to 0.6 m/s). The BoxDDP-fed reference loop is skipped here:
# a single receding-horizon solve is latency-bound, faster on a CPU than on a GPU.
defaults:
  - override /data: paper
  # the committed net's sampling scheme: vnqp/conf/sampling/paper_trot.yaml, paper_bound.yaml
  - override /sampling: paper_${gait}
eval_seconds: 10.0
eval_exact_seconds: 0.0
# the committed nets were trained without symmetric copies (valuenet.symmetries)
valuenet:
  symmetries: []
commands: [[0.3, 0.0], [0.6, 0.0], [-0.3, 0.0], [-0.6, 0.0], [0.0, 0.3], [0.0, -0.3],
           [0.0, 0.6]]
