# @package _global_
# F1 on 64^3 volumes, fine-tuned from the shipped 32^3 weights on real and procedural chairs (issues 12, 13):
#   python train.py experiment=completion_real64
# The data of completion_real_mix (the first 600 shapes of ModelNet10's training chairs interleaved with
# procedural ones, shapes_ratio 0.67; 5 observations a shape of 1, 1, 2, 5 and 10 views, cameras of seed 2) fused
# at 64^3 instead of 32^3: a grid of 32^3 bounds the one-view IoU on these chairs below the issue's target (the exact
# SDF at the grid's points, interpolated: 0.58; 64^3: 0.83 — README, "How far a 32^3 grid can go"). The UNets are
# fully convolutional, so the shipped 32^3 weights start the 64^3 network (init_weights allows `resolution` to
# differ); each step costs about 6 times a 32^3 one. Caches, built first when missing, or beforehand:
#   python -m objmap.data.prepare task=completion out=${cache_root}/mix_real64 split=train limit=600 seed=2 \
#       views=1,1,2,5,10 shapes=${real_chairs} shapes_ratio=0.67 resolution=64 workers=2
#   python -m objmap.data.prepare task=completion out=${cache_root}/proc64 split=val limit=20 resolution=64
# Measured after training on ModelNet10's test chairs and the procedural test chairs at 64^3 (README).
# In the mapper: mapper.volume_resolution=64 mapper.weights.completion=<exported .pt>.
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - override /task: completion

real_chairs: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/train
init_weights: shipped
data:
  root: ${cache_root}/mix_real64
  n_points: 1024
  batch_size: 8
  mirror_prob: 0.5
  cache_shapes: 600
  cache_settings: {shapes: "${real_chairs}", shapes_ratio: 0.67, seed: 2, views: "1,1,2,5,10", resolution: 64}
  val_root: ${cache_root}/proc64
  val_cache_settings: {resolution: 64}
  val_cache_shapes: 20
model:
  net:
    resolution: 64
  lr_net: 5.0e-4
  lr_codes: 1.0e-3
trainer:
  max_epochs: 6          # 375 steps an epoch at batch 8 (3000 observations), about 1.5 s a step on 2 cores
  check_val_every_n_epoch: 2
  precision: auto
  max_time: "00:01:15:00"
