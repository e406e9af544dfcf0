# @package _global_
# F1 on 64^3 volumes with a context level (issue 12), grown from objmap/weights/completion_real64_all.pt:
#   python train.py experiment=completion_real64_ctx
# Behind the 2x2x2 stem, the TSDF UNet's three levels run at 32^3, 16^3 and 8^3 on a 64^3 volume, so its deepest
# 3x3x3 kernels span an eighth of the cube (at 32^3 they spanned a quarter): one view shows the near half of a
# chair and the net cannot see far enough to place the far legs and the back. One context level (128 maps at 4^3,
# whose kernels span the whole cube) enters the deepest level through a zero-initialised 1x1x1 convolution, so
# the grown net starts as completion_real64_all (train.py's init_weights adds the level; its tensors start as
# built). Measured before the run: the old weights reach IoU 0.485 at one view on 30 of their own training
# chairs against 0.463 on the test chairs, so they underfit. 60 steps (batch 8, 64^3) on a 2-core Zen 4: 91 s
# without the context level, 108-118 s with it, the same with 1024 or 4096 query points an item (the UNets are the
# cost), so 4096 here; about 20 minutes an epoch there (811 steps).
# Same data as completion_real64_all (the mix_real64 cache of 1297 shapes; its command is there).
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - completion_real64_all
  - _self_

init_weights: objmap/weights/completion_real64_all.pt
data:
  n_points: 4096
model:
  net:
    context_channels: [128]
  lr_net: 5.0e-4
trainer:
  max_epochs: 3
  check_val_every_n_epoch: 1
  max_time: "00:01:15:00"
