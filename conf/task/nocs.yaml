# @package _global_
# F_n, the canonical correspondence network, trained end to end through weighted Umeyama:
#   python train.py task=nocs            (python train.py experiment=nocs_ship for the shipped weights)
# Needs the nocs caches: python -m objmap.data.prepare task=nocs out=${cache_root} split=train|val
defaults:
  - override /data: nocs
  - override /model: nocs
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 1
  gradient_clip_val: 1.0
