# ValueNet and its training (vnqp.valuenet.TrainConfig; its defaults are the only ones):
# the paper's 3 x 256 tanh MLP, Adam 3e-4, batch 128, 256 epochs, L1 on normalised targets;
# a progress line every log_every=16 epochs. ckpt_dir/log_dir null: <run dir>/checkpoints
# and <run dir>/valuenet. devices: data-parallel over this many devices (0: all; changes
# only the rounding). init_from: fine-tune from a checkpoint dir (its weights and
# normalisers). symmetries: [auto] also trains on the copies of the training split under
# every half turn / mirror the gait and robot allow ([]: none; names: turn, mirror_y,
# mirror_x; docs/data.md). Experiment presets set only what they change; `vnqp --cfg job`
# prints all.
