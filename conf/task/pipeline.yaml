# @package _global_
# The object branch trained end to end through the mapper's stages (objmap.training.pipeline):
#   python train.py task=pipeline init_weights=shipped      (F1 fine-tuned from the shipped weights, F_n too)
# Reads the pipeline caches (conf/data/pipeline.yaml), built before training when missing.
defaults:
  - override /data: pipeline
  - override /model: pipeline
trainer:
  max_epochs: 4
  check_val_every_n_epoch: 1
  gradient_clip_val: 1.0
