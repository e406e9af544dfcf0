# @package _global_
# F_n, the canonical correspondence network, trained end to end through weighted Umeyama:
#   python train.py task=nocs            (python train.py experiment=nocs_ship for the shipped weights)
# Reads the nocs caches (conf/data/nocs.yaml), built before training when missing (data.build_missing=false: not)
defaults:
  - override /data: nocs
  - override /model: nocs
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 1
  gradient_clip_val: 1.0
