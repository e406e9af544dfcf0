# @package _global_
# F0 fine-tuned on real chair models mixed with procedural ones (issue 12):
#   OMP_NUM_THREADS=1 python train.py experiment=deepsdf_real
# Starts the network from the shipped weights (init_weights=shipped; the latent table starts afresh: one code a
# training shape) and trains on ${cache_root}/mix/deepsdf/train: ModelNet10's training chairs interleaved evenly
# with procedural training chairs (shapes_ratio 0.5: the first 300 shapes are 150 of each), built first when
# missing (~1 s a shape on one core), or beforehand with
#   python -m objmap.data.prepare task=deepsdf out=${cache_root}/mix split=train limit=300 \
#       shapes=${real_chairs} shapes_ratio=0.5
# Validation: the 20 procedural validation chairs (${cache_root}/deepsdf/val), as for the shipped weights.
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - override /task: deepsdf

real_chairs: ${oc.env:OBJMAP_DATA,../shared/data}/chairs/modelnet10/train
init_weights: shipped
data:
  root: ${cache_root}/mix
  n_points_per_item: 2048
  shapes_per_batch: 16
  epoch_repeats: 10
  n_val_shapes: 4
  cache_shapes: 300
  cache_settings: {shapes: "${real_chairs}", shapes_ratio: 0.5}
  val_root: ${cache_root}
  val_cache_settings: {}
  val_cache_shapes: 20
model:
  lr_net: 2.5e-4         # a fine-tune: half of the shipped run's
  lr_codes: 1.0e-3
  code_reg: 1.0e-4
  scheduler:
    _target_: torch.optim.lr_scheduler.CosineAnnealingLR
    _partial_: true
    T_max: ${trainer.max_epochs}
    eta_min: 1.0e-5
  scheduler_interval: epoch
trainer:
  max_epochs: 4          # 188 steps an epoch (10 passes over 300 shapes at 16 a batch)
  check_val_every_n_epoch: 2
  precision: auto
  max_time: "00:01:20:00"
