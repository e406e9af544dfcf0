# @package _global_
# The shipped F1 weights (objmap/weights/completion.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=completion_ship
# Needs completion/train (240 shapes x 4 observations) and completion/val (20 shapes) under ${cache_root}.
# Measured (2-core machine, this run and the ConvONet run side by side, one thread each): 0.6-0.8 s a step
# under bf16-mixed, 60 steps an epoch -> 70 epochs (4200 steps) in 50 min. Validation every 5 epochs. The
# training items are mirrored across x = 0 half the time (the chairs are symmetric: twice the observations).
# Half the query points of the trial default (1024) and twice its learning rate: more steps per minute, the
# same validation IoU at equal steps. max_time caps the run on a busier machine (last.ckpt is kept).
defaults:
  - override /task: completion
data:
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5      # mirrored across x = 0 half the time (the chairs are symmetric)
model:
  lr_net: 2.0e-3
  lr_codes: 1.0e-3
trainer:
  max_epochs: 70
  check_val_every_n_epoch: 5
  precision: bf16-mixed
  max_time: "00:01:00:00"
