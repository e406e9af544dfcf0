# @package _global_
# The shipped ConvONet-style baseline (objmap/weights/conet.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=conet_ship
# Trained as honestly as F1: the same data (completion/train, the partial point clouds of the same views),
# batch, query points, optimiser, learning rate, cosine schedule, precision and number of epochs as
# completion_ship. Under bf16-mixed a ConvONet step costs about what an F1 step does here (measured side by
# side: 3.3 vs 3.5 s on the shared 2-core machine), so the wall-clock budget is the same too (~35-40 min).
defaults:
  - override /task: conet
data:
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5      # mirrored across x = 0 half the time (the chairs are symmetric)
model:
  lr_net: 2.0e-3
trainer:
  max_epochs: 70
  check_val_every_n_epoch: 5
  precision: bf16-mixed
  max_time: "00:00:58:00"
