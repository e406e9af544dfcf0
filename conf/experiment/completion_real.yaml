# @package _global_
# F1 fine-tuned on real chair models mixed with procedural ones (issue 12):
#   OMP_NUM_THREADS=1 python train.py experiment=completion_real
# Starts the network from the shipped weights (init_weights=shipped; the latent table starts afresh) and trains
# on ${cache_root}/mix/completion/train: ModelNet10's training chairs interleaved evenly with procedural training
# chairs (shapes_ratio 0.5: the first 400 shapes are 200 of each), 4 observations of 1-10 views a shape, built
# first when missing (~5 s a shape on one core), or beforehand with
#   python -m objmap.data.prepare task=completion out=${cache_root}/mix split=train limit=400 \
#       shapes=${real_chairs} shapes_ratio=0.5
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
  lr_net: 5.0e-4         # a fine-tune: a quarter of the shipped run's
  lr_codes: 1.0e-3
trainer:
  max_epochs: 6          # 100 steps an epoch at batch 16 (1600 observations); ~15 min on one core alone
  check_val_every_n_epoch: 3
  precision: auto
  max_time: "00:00:30:00"
