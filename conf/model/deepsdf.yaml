# F0, the DeepSDF auto-decoder, with its latent table (objmap.training.deepsdf).
_target_: objmap.training.deepsdf.DeepSDFModule
net:
  _target_: objmap.networks.deepsdf.DeepSDF
  latent_dim: 64
  hidden: 256            # chosen by bench/bench_deepsdf.py: ReLU under bf16 autocast
  n_layers: 8
  skip_at: 4
  activation: relu
  weight_norm: false
  tanh: true
optimizer:
  _target_: torch.optim.Adam
  _partial_: true        # called with two parameter groups (decoder, codes), lr set per group below
scheduler: null
scheduler_interval: epoch
n_shapes: null           # the training cache's shape count (from the data module)
lr_net: 5.0e-4
lr_codes: 1.0e-3
delta: 0.1               # clamp of the L1 loss: a tenth of the unit-diagonal shape
code_reg: 1.0e-4
code_reg_ramp_steps: 0
code_init_std: 0.01
val_fit_iters: 200
val_fit_lr: 5.0e-3
val_fit_points: 2048
val_mesh_resolution: 65
val_chamfer_points: 30000
