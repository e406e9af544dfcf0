# @package _global_
# A licence-clean F1 on 64^3 volumes (issues 12 and 13): procedural chairs only, no ModelNet, in one run from the
# shipped 32^3 weights:
#   python train.py experiment=completion_clean64
# The 64^3 weights that map real chairs best (completion_real64_jitter) were trained on ModelNet10, whose terms
# allow research use only, so they cannot be the default. This run uses what that chain of five runs found, at
# once: 64^3 volumes (init_weights lets the resolution differ), a context level and the mirrored input (both grown
# from the shipped weights: their tensors start as the identity / at zero, train.py's init_weights), 4096 query
# points an item, pose jitter on half the items. Real chairs (ModelNet10's and IKEA's test chairs) are for
# evaluation only; none is trained on.
# Caches, built first when missing, or beforehand (two processes: the 800 shapes in about 12 minutes on a 2-core
# Zen 5):
#   python -m objmap.data.prepare task=completion out=${cache_root}/proc64 split=train limit=800 seed=2 \
#       views=1,1,2,5,10 resolution=64 workers=2
#   python -m objmap.data.prepare task=completion out=${cache_root}/proc64 split=val limit=20 resolution=64
# The learning rate follows a cosine over max_epochs (500 steps an epoch at batch 8): keep max_epochs within
# max_time on the machine at hand.
defaults:
  - override /task: completion

init_weights: shipped
data:
  root: ${cache_root}/proc64
  n_points: 4096
  batch_size: 8
  mirror_prob: 0.5
  cache_shapes: 800
  cache_settings: {seed: 2, views: "1,1,2,5,10", resolution: 64}
  val_root: ${cache_root}/proc64
  val_cache_settings: {resolution: 64}
  val_cache_shapes: 20
  pose_jitter:
    prob: 0.5
    rotation_deg: 4.0      # median angle 2.7 degrees
    translation: 0.015     # per axis: median offset 0.023 of the chair's diagonal
    scale: 0.03            # median scale error 2%
model:
  net:
    resolution: 64
    context_channels: [128]
    mirror_input: true
  lr_net: 5.0e-4
  lr_codes: 1.0e-3
trainer:
  max_epochs: 8            # 4000 steps; 1.2 steps a second on a 2-core Zen 5 (bf16-mixed), about an hour
  check_val_every_n_epoch: 1
  precision: auto
  max_time: "00:01:10:00"
