# @package _global_
# The shipped F_n weights (objmap/weights/nocs.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=nocs_ship
# Trains on the main nocs train cache (10% outliers) plus a cache of other views of the first 150 train
# shapes without outliers, so that the net does not come to rely on outliers being there (trained on the
# 10% cache alone its scale error on the same clouds without their outliers was 14% instead of 3%). Every cache is
# built first when missing (300 + 150 train shapes, 20 val shapes, ~2.5 s a shape here, ~20 min), or beforehand with
#   python -m objmap.data.prepare task=nocs out=${cache_root} split=train limit=300
#   python -m objmap.data.prepare task=nocs out=${cache_root} split=val limit=20
#   python -m objmap.data.prepare task=nocs out=${cache_root}/nocs_clean split=train limit=150 outlier_fraction=0.0 seed=1
# 3000 steps of 16 clouds (~13 passes over the 300 x 8 + 150 x 8 clouds) with a cosine learning rate: about
# 36 minutes of CPU time on one core of this machine (0.65-0.72 s a step, plus validation).
# max_time stops a run on a busy machine at 60 minutes (the last checkpoint is kept).
defaults:
  - override /task: nocs
seed: 0
trainer:
  max_epochs: -1
  max_steps: 3000
  max_time: "00:01:00:00"
  check_val_every_n_epoch: 2      # an epoch is 225 steps
  gradient_clip_val: 1.0
  log_every_n_steps: 20
  enable_progress_bar: false
callbacks:
  model_checkpoint:       # also at the last step (3000 is mid-epoch: an epoch-end checkpoint would miss it)
    every_n_epochs: null
    every_n_train_steps: 500
data:
  batch_size: 16
  extra_train_roots:
    - root: ${cache_root}/nocs_clean
      cache_shapes: 150
      cache_settings: {outlier_fraction: 0.0, seed: 1}
model:
  optimizer:
    lr: 1.0e-3
  scheduler:
    _target_: torch.optim.lr_scheduler.CosineAnnealingLR
    _partial_: true
    T_max: ${trainer.max_steps}
    eta_min: 1.0e-5
  scheduler_interval: step
  lambda_corr: 1.0
  lambda_pose: 1.0
  lambda_rot: 1.0
  lambda_trans: 3.0
  lambda_scale: 1.0
  pose_warmup_start: 300
  pose_warmup_steps: 500
  roll_deg: 15.0
  min_points: 512
  max_points: 1024
