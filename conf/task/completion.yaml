# @package _global_
# F1, the TSDF-conditioned completion network (3D UNets over TSDF and weights, latent table, BCE occupancy):
#   python train.py task=completion      (python train.py experiment=completion_ship for the shipped weights)
# Needs the completion caches: python -m objmap.data.prepare task=completion out=${cache_root} split=train|val
defaults:
  - override /data: completion
  - override /model: completion
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 2
