# F_n -> weighted Umeyama -> Sim(3) loss + correspondence loss (objmap.training.nocs).
_target_: objmap.training.nocs.NocsModule
net:
  _target_: objmap.networks.nocs.NocsNet
  local_widths: [64, 64]
  global_widths: [128, 256]
  n_centres: 128
  radii: [0.25, 0.5]        # in units of the cloud's median radius
  n_neighbours: [16, 32]
  sa_widths: [64, 128]
  n_interpolate: 3
  head_widths: [256, 128]
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
scheduler: null
scheduler_interval: step
lambda_corr: 1.0
lambda_pose: 1.0
lambda_rot: 1.0
lambda_trans: 1.0
lambda_scale: 1.0
pose_warmup_start: 200
pose_warmup_steps: 300
corr_beta: 0.02
corr_outliers: true      # false: the correspondence loss on the object's points only (outliers have no NOCS)
roll_deg: 15.0
min_points: 512
max_points: 1024
success_deg: 10.0
success_m: 0.05
