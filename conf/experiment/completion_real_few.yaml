# @package _global_
# F1 fine-tuned on few-view observations of real chairs mixed with procedural ones (issue 12):
#   OMP_NUM_THREADS=1 python train.py experiment=completion_real_few
# As completion_real, but the training cache holds 4 observations of 1, 1, 2 and 3 views a shape (the few-view
# cache of the shipped recipe, here of ModelNet10's training chairs interleaved with procedural ones):
#   python -m objmap.data.prepare task=completion out=${cache_root}/mix_few split=train limit=400 seed=1 \
#       views=1,1,2,3 shapes=${real_chairs} shapes_ratio=0.5
# Validation: the 20 procedural validation chairs (${cache_root}/completion/val). The held-out real set is
# ModelNet10's test split:
#   python -m objmap.eval.nets net=completion shapes=${real_chairs_test} weights=<exported .pt>
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - override /task: completion

real_chairs: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/train
real_chairs_test: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/test
init_weights: shipped
data:
  root: ${cache_root}/mix_few
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5
  cache_shapes: 400
  cache_settings: {shapes: "${real_chairs}", shapes_ratio: 0.5, seed: 1, views: "1,1,2,3"}
  val_root: ${cache_root}
  val_cache_settings: {}
  val_cache_shapes: 20
model:
  lr_net: 5.0e-4         # a fine-tune: a quarter of the shipped run's
  lr_codes: 1.0e-3
trainer:
  max_epochs: 6          # 100 steps an epoch at batch 16 (1600 observations)
  check_val_every_n_epoch: 3
  precision: auto
  max_time: "00:00:40:00"
