# The object branch trained end to end (objmap.training.pipeline): back-projection -> NocsInit (F_n + Umeyama)
# -> coarse Gauss-Newton with F0 (detached step) -> TSDFFusion with the estimated poses -> F1; losses: occupancy
# BCE in the estimated canonical frame, RenderLoss of F1 against the observed depth, F_n's Sim(3) loss.
defaults:
  - /estimator@estimator: default   # the mapper's estimator settings (conf/estimator/default.yaml)
  - _self_
_target_: objmap.training.pipeline.PipelineModule
net:                       # F1 (init_weights=shipped starts it from the shipped weights)
  _target_: objmap.networks.completion.CompletionNet
  resolution: 32
  volume_size: 1.1
  feature_dim: 32
  confidence_dim: 1
  latent_dim: 32
  channels: [16, 32, 64]
  convs_per_level: [1, 2, 2]
  decoder_convs_per_level: 1
  weight_channels: [8, 16]
  weight_convs_per_level: 1
  patch: 2
  hidden: 64
  n_blocks: 3
  n_frequencies: 0
  weight_max: 10.0
  observed_channel: false
  norm: group
nocs_weights: shipped      # F_n (trained too with train_nocs)
deepsdf_weights: shipped   # F0 (frozen: the coarse solve's prior)
estimator:
  coarse_iters: 3          # fewer than the mapper's 5: the solve runs on every frame of every snippet
truncation_voxels: 1.5     # the mapper's (mapper.truncation_voxels)
interpolation: edge_aware  # depth look-ups bilinear (continuous in the pose: gradients reach F_n through the fusion) except across depth edges (nearest); README: measured
max_weight: 64.0
train_nocs: true
lr_net: 2.0e-4
lr_nocs: 1.0e-4
lambda_occ: 1.0
lambda_render: 1.0
lambda_nocs: 0.1
lambda_replay: 1.0        # the offline occupancy loss on data.replay's batches (unused without it)
render_rays: 128
render_band: 0.05
corr_beta: 0.02
min_points: 50
optimizer:
  _target_: torch.optim.Adam
  _partial_: true          # called with the parameter groups (F1, F_n), lr set per group
scheduler: null
scheduler_interval: epoch
