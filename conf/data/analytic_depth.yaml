_target_: objmap.training.render_fit.AnalyticDepthDataModule
shape:
  _target_: objmap.world.analytic.toy_chair
  _partial_: true
box_size: 1.2
camera:
  _target_: objmap.world.analytic.CameraSpec
  width: 160
  height: 120
  fx: 150.0
  fy: 150.0
  cx: 79.5
  cy: 59.5
orbit:
  _target_: objmap.world.analytic.OrbitSpec
  n_views: 12
  radius: 1.6
  elevation_deg: 30.0
rays_per_batch: 1024
train_batches: 100
val_batches: 4
seed: ${seed}
