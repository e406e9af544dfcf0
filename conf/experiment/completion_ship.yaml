# @package _global_
# The shipped F1 weights (objmap/weights/completion.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=completion_ship
# Needs completion/train (240 shapes x 4 observations) and completion/val (20 shapes) under ${cache_root}.
# Measured in trials (240 training shapes, one core of a 2-core machine shared with ~7 other jobs): 2.4-3.5 s a
# step under bf16-mixed (1.8x the float32 speed on this CPU's AMX; validation unchanged), 60 steps an epoch ->
# 12 epochs in ~30-42 min. max_time caps the run if the machine is busier than that (last.ckpt is written when
# it stops). Half the query points of the trial default (1024) and twice its learning rate: more steps per
# minute, the same validation IoU at equal steps.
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
  max_time: "00:00:58:00"
