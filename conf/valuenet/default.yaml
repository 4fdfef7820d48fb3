# ValueNet and its training (paper): 3 x 256 tanh MLP, Adam 3e-4, batch 128, 256 epochs,
# L1 on normalised targets. ckpt_dir/log_dir null: <run dir>/checkpoints and <run dir>/valuenet.
model:
  width: 256
  depth: 3
  activation: tanh
  normalize_features: true
learning_rate: 3.0e-4
batch_size: 128
epochs: 256
val_fraction: 0.1
seed: 0
checkpoint_every: 16
max_to_keep: 3
ckpt_dir: null
log_dir: null
restart: false
log_every: 16
scan_unroll: 1
devices: 0  # data-parallel over this many devices (0: all); the result changes only by rounding
init_from: null  # fine-tune: a checkpoint dir whose weights and normalisers training starts from
