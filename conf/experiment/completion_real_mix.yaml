# @package _global_
# F1 fine-tuned on 400 real chair models mixed with 200 procedural ones, few and many views (issue 12):
#   python train.py experiment=completion_real_mix
# Starts the network from the shipped weights (init_weights=shipped; the latent table starts afresh). Training
# cache ${cache_root}/mix_real/completion/train: the first 600 shapes of ModelNet10's training chairs interleaved
# evenly with procedural training chairs (shapes_ratio 0.67: about 400 real and 200 procedural), 5 observations
# a shape of 1, 1, 2, 5 and 10 views (cameras of seed 2, which the shipped weights never saw), built first when
# missing, or beforehand (two processes):
#   python -m objmap.data.prepare task=completion out=${cache_root}/mix_real split=train limit=600 seed=2 \
#       views=1,1,2,5,10 shapes=${real_chairs} shapes_ratio=0.67 workers=2
# Validation: the 20 procedural validation chairs (${cache_root}/completion/val), as for the shipped weights;
# the real held-out set is ModelNet10's test split, measured after training with
#   python -m objmap.eval.nets net=completion shapes=${real_chairs_test} weights=<exported .pt>
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - override /task: completion

real_chairs: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/train
real_chairs_test: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/test
init_weights: shipped
data:
  root: ${cache_root}/mix_real
  n_points: 1024
  batch_size: 16
  mirror_prob: 0.5
  cache_shapes: 600
  cache_settings: {shapes: "${real_chairs}", shapes_ratio: 0.67, seed: 2, views: "1,1,2,5,10"}
  val_root: ${cache_root}
  val_cache_settings: {}
  val_cache_shapes: 20
model:
  lr_net: 5.0e-4         # a fine-tune: a quarter of the shipped run's
  lr_codes: 1.0e-3
trainer:
  max_epochs: 12         # 188 steps an epoch at batch 16 (3000 observations)
  check_val_every_n_epoch: 2
  precision: auto
  max_time: "00:00:45:00"
