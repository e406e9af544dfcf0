# @package _global_
# The shipped F0 weights (objmap/weights/deepsdf.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=deepsdf_ship
# Reads the deepsdf caches (300 train shapes, 20 val shapes; conf/data/deepsdf.yaml) under ${cache_root}, built
# first when missing (~0.8 s a shape here, ~4 min), or beforehand with
#   python -m objmap.data.prepare task=deepsdf out=${cache_root} split=train limit=300
#   python -m objmap.data.prepare task=deepsdf out=${cache_root} split=val limit=20
# 20 epochs x 10 passes over the 300 shapes = 3760 steps of 16 shapes x 2048 samples under bf16 autocast,
# cosine-decayed learning rates, 5 validations (4 val shapes each). Measured 2026-12-15 with
# OMP_NUM_THREADS=1 on the 2-core machine shared with other jobs: 36.6 min wall; val/chamfer_l1 0.0153,
# 0.0071, 0.0063, 0.0062, 0.0061 at epochs 4-20; test split (50 shapes, objmap.eval.deepsdf.evaluate_deepsdf):
# Chamfer-L1 from full samples mean 0.0068 / median 0.0055, from one partial view 0.0141 / 0.0113.
defaults:
  - override /task: deepsdf
data:
  n_points_per_item: 2048
  shapes_per_batch: 16
  epoch_repeats: 10
  n_val_shapes: 4
model:
  lr_net: 5.0e-4
  lr_codes: 1.0e-3
  code_reg: 1.0e-4
  scheduler:
    _target_: torch.optim.lr_scheduler.CosineAnnealingLR
    _partial_: true
    T_max: ${trainer.max_epochs}
    eta_min: 1.0e-5
  scheduler_interval: epoch
trainer:
  max_epochs: 20
  check_val_every_n_epoch: 4
  precision: auto   # bf16-mixed where the accelerator runs bf16 natively (the shipped weights were trained so), else 32-true
