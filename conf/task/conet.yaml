# @package _global_
# The ConvONet-style baseline (partial point cloud only, no TSDF, no latent), on F1's data:
#   python train.py task=conet           (python train.py experiment=conet_ship for the shipped weights)
# Reads the completion caches (conf/data/completion.yaml), built before training when missing (data.build_missing=false: not)
defaults:
  - override /data: completion
  - override /model: conet
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 2
