# @package _global_
# The shipped ConvONet-style baseline (objmap/weights/conet.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=conet_ship
# Trained as honestly as F1: the same data (completion/train and few_views/completion/train, the partial
# point clouds of the same views, mirrored the same way; built first when missing; see completion_ship for the
# commands), batch, query points, optimiser, learning rate, cosine schedule, precision and number of epochs (21,
# 4200 steps) as completion_ship, side by side with it (one thread each on the 2 cores). max_time 60 min: on a
# busier machine the run stops early with last.ckpt kept, and the model card says how many epochs it had.
defaults:
  - override /task: conet
data:
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5      # mirrored across x = 0 half the time (the chairs are symmetric)
  extra_train_roots:
    - root: ${cache_root}/few_views
      cache_shapes: 400
      cache_settings: {seed: 1, views: "1,1,2,3"}
model:
  lr_net: 2.0e-3
trainer:
  max_epochs: 21
  check_val_every_n_epoch: 3
  precision: auto   # bf16-mixed where the accelerator runs bf16 natively (the shipped weights were trained so), else 32-true
  max_time: "00:01:00:00"
