# @package _global_
# F1 on 64^3 volumes with the mirrored input (issue 12), grown from objmap/weights/completion_real64_ctx.pt:
#   python train.py experiment=completion_real64_mirror
# Most chairs are symmetric about the plane x = 0 of the canonical frame (bounding-box centre, front +z), so one
# view's unseen side is often its seen side mirrored. Measured before the run with the ctx weights unchanged, on
# 24 ModelNet10 test chairs at one view: filling unobserved voxels from their mirror images raised IoU by only
# +0.003 to +0.006 (standard error 0.017: asymmetric chairs lose) but completeness from 0.0178 to 0.0154, and
# averaging the occupancy of the input and of its mirror image by +0.009 +- 0.003. So the UNets get the mirror
# image as a second channel (mirror_input) and learn where to trust it; its kernels start at zero (train.py's
# init_weights widens the first convolutions), so the grown net starts as completion_real64_ctx.
# Same data as completion_real64_all (the mix_real64 cache of 1297 shapes; its command is there).
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - completion_real64_ctx
  - _self_

init_weights: objmap/weights/completion_real64_ctx.pt
model:
  net:
    mirror_input: true
  lr_net: 5.0e-4
trainer:
  max_epochs: 5            # the cosine's length; the run was stopped after 3 epochs (val IoU 0.776 / 0.787 / 0.795)
  max_steps: 2430          # 3 epochs of 810 steps: what the shipped weights saw
  check_val_every_n_epoch: 1
  max_time: "00:01:10:00"
