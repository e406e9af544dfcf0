# The ConvONet-style baseline: partial point cloud -> local PointNet -> grid -> 3D UNet -> decoder.
# Same data, loss, optimiser and schedule as F1 (objmap.training.completion.ConvONetModule).
_target_: objmap.training.completion.ConvONetModule
net:
  _target_: objmap.networks.completion.ConvONet
  resolution: 32
  volume_size: 1.1
  feature_dim: 32
  point_dim: 8
  point_hidden: 32
  point_blocks: 3
  channels: [16, 32, 64]
  convs_per_level: [1, 2, 2]
  decoder_convs_per_level: 1
  patch: 2
  hidden: 64
  n_blocks: 3
  n_frequencies: 0
  norm: group
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${trainer.max_epochs}
  eta_min: 1.0e-5
scheduler_interval: epoch
lr_net: 1.0e-3
