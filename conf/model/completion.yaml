# F1, the TSDF-conditioned completion network with its latent table (objmap.training.completion).
_target_: objmap.training.completion.CompletionModule
net:
  _target_: objmap.networks.completion.CompletionNet
  resolution: 32           # the cache's volumes (32^3 over a cube of 1.1)
  volume_size: 1.1
  feature_dim: 32          # theta_t channels (the paper's 32)
  confidence_dim: 1        # theta_c channels (the paper's 1)
  latent_dim: 32           # z1 (the paper's 32)
  channels: [16, 32, 64]   # TSDF UNet levels, behind a 2x2x2 space-to-depth stem (patch)
  convs_per_level: [1, 2, 2]
  decoder_convs_per_level: 1
  weight_channels: [8, 16]
  weight_convs_per_level: 1
  patch: 2
  hidden: 64               # decoder: 3 fully connected ResNet blocks
  n_blocks: 3
  n_frequencies: 0
  weight_max: 10.0
  observed_channel: false  # the paper's split (true: +0.02 IoU at one view, worse in the mapper; see completion_ship)
  norm: group
  context_channels: []     # coarser TSDF UNet levels below the deepest, added through a zero-initialised 1x1x1 conv
  mirror_input: false      # also the input mirrored in x (chairs are mostly left-right symmetric) as a second channel
optimizer:
  _target_: torch.optim.Adam
  _partial_: true          # called with two parameter groups (network, codes), lr set per group below
scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${trainer.max_epochs}
  eta_min: 1.0e-5
scheduler_interval: epoch
n_shapes: null             # the training cache's shape count (from the data module)
lr_net: 1.0e-3
lr_codes: 1.0e-3
code_reg: 1.0e-4
code_init_std: 0.01
latent_dropout: 0.5        # half the items train with z1 = 0, the code the mapper starts from
