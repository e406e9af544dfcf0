_target_: objmap.training.render_fit.RenderFitModule
net:
  _target_: objmap.networks.blocks.CoordinateSDF
  hidden: 128
  n_layers: 5
  n_frequencies: 4
  activation: relu
  init_radius: 0.3
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: 2000
sigma: 0.02
n_samples: 48
lambda_render: 1.0
lambda_sdf: 1.0
mesh_resolution: 64
