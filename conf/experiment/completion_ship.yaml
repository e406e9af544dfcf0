# @package _global_
# The shipped F1 weights (objmap/weights/completion.pt):
#   OMP_NUM_THREADS=1 python train.py experiment=completion_ship
# Reads, under ${cache_root} (each built first when missing: 820 shapes, ~4 s a shape here, ~1 h; or beforehand):
#   completion/train  400 shapes x 4 observations of 1-10 views (uniform):
#       python -m objmap.data.prepare task=completion out=${cache_root} split=train limit=400
#   few_views/completion/train  the same 400 shapes, 4 more observations of 1, 1, 2 and 3 views (other cameras):
#       python -m objmap.data.prepare task=completion out=${cache_root}/few_views split=train limit=400 seed=1 views=1,1,2,3
#   completion/val  20 shapes: python -m objmap.data.prepare task=completion out=${cache_root} split=val limit=20
# 3200 observations, 200 steps an epoch at batch 16; 21 epochs (4200 steps, as the 70 epochs over 240 shapes
# of the previous weights), validation every 3. Measured (2-core machine, one thread): 0.55-0.75 s a step, see
# the model card. The ConvONet run (conet_ship) has the same data and schedule. The training items are
# mirrored across x = 0 half the time (the chairs are symmetric). max_time caps the run on a busier machine
# (last.ckpt is kept). Measured and not shipped: model.net.observed_channel=true (the TSDF UNet also sees
# weight > 0) took the 50 test chairs' IoU at one view from 0.622 to 0.643 (0.665 -> 0.676 at 2 views) but
# in the mapper's volumes (60 frames fused with estimated poses) its completions fell below the raw TSDF on
# two of the three demo chairs (IoU 0.135 / 0.040 against 0.150 / 0.091), and chairs were lost and
# relocalised 23 times in 60 frames (5 with the shipped net).
defaults:
  - override /task: completion
data:
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5      # mirrored across x = 0 half the time (the chairs are symmetric)
  extra_train_roots:
    - root: ${cache_root}/few_views
      cache_shapes: 400
      cache_settings: {seed: 1, views: "1,1,2,3"}
model:
  lr_net: 2.0e-3
  lr_codes: 1.0e-3
trainer:
  max_epochs: 21
  check_val_every_n_epoch: 3
  precision: auto   # bf16-mixed where the accelerator runs bf16 natively (the shipped weights were trained so), else 32-true
  max_time: "00:01:00:00"
