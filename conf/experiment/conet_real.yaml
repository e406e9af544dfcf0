# @package _global_
# The ConvONet-style baseline fine-tuned on the same real + procedural chairs as F1 (experiment=completion_real),
# so that the comparison on real chairs stays fair:
#   OMP_NUM_THREADS=1 python train.py experiment=conet_real
# Same data, schedule and validation as completion_real (see there); starts from the shipped conet weights.
defaults:
  - override /task: conet

real_chairs: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/train
init_weights: shipped
data:
  root: ${cache_root}/mix
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5
  cache_shapes: 400
  cache_settings: {shapes: "${real_chairs}", shapes_ratio: 0.5}
  val_root: ${cache_root}
  val_cache_settings: {}
  val_cache_shapes: 20
model:
  lr_net: 5.0e-4
trainer:
  max_epochs: 6
  check_val_every_n_epoch: 3
  precision: auto
  max_time: "00:00:30:00"
