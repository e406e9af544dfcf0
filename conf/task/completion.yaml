# @package _global_
# F1, the TSDF-conditioned completion network (3D UNets over TSDF and weights, latent table, BCE occupancy):
#   python train.py task=completion      (python train.py experiment=completion_ship for the shipped weights)
# Reads the completion caches (conf/data/completion.yaml), built before training when missing (data.build_missing=false: not)
defaults:
  - override /data: completion
  - override /model: completion
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 2
