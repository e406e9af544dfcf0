# @package _global_
# A one-minute run of render_fit: python train.py experiment=render_fit_quick
defaults:
  - override /task: render_fit
trainer:
  max_epochs: 5
  check_val_every_n_epoch: 5
data:
  train_batches: 60
