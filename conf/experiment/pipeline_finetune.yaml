# @package _global_
# The object branch fine-tuned end to end through the mapper's stages (issue 13):
#   OMP_NUM_THREADS=1 python train.py experiment=pipeline_finetune
# F1 starts from the shipped weights (init_weights=shipped), F_n from its shipped weights (model.nocs_weights),
# F0 is the shipped prior, frozen. Reads ${cache_root}/pipeline/{train,val}: 120 procedural training chairs x 2
# snippets of 1-6 frames (a moving chair, an orbiting camera, depth noise), 10 validation chairs; built first when
# missing (~8 s a shape on one core), or beforehand with
#   python -m objmap.data.prepare task=pipeline out=${cache_root} split=train limit=120
#   python -m objmap.data.prepare task=pipeline out=${cache_root} split=val limit=10
# Validation: F1's IoU (code 0) of the snippets' volumes fused with the estimated poses, in the estimated frame.
defaults:
  - override /task: pipeline
init_weights: shipped
data:
  cache_shapes: 120
  val_cache_shapes: 10
  batch_size: 2
model:
  lr_net: 2.0e-4
  lr_nocs: 3.0e-5
  estimator:
    coarse_iters: 2
trainer:
  max_epochs: 3            # 120 steps an epoch
  check_val_every_n_epoch: 1
  max_time: "00:00:55:00"
