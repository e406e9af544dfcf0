# @package _global_
# F1 on 64^3 volumes, continued from objmap/weights/completion_real64.pt on every ModelNet10 training chair (issue 12):
#   python train.py experiment=completion_real64_all
# completion_real64 saw the first 600 shapes of this cache (402 real, 198 procedural) for 6 epochs and was still
# improving (val IoU 0.716 -> 0.734 -> 0.752). This run takes all 869 ModelNet10 training chairs interleaved with
# 428 procedural ones (shapes_ratio 0.67, the same interleaving, so the first 600 shapes are completion_real64's),
# 5 observations a shape of 1, 1, 2, 5 and 10 views, fused at 64^3. The cache, built first when missing, or
# beforehand (two processes: 39 minutes on a 2-core Zen 4; an existing mix_real64 cache is extended, not rebuilt):
#   python -m objmap.data.prepare task=completion out=${cache_root}/mix_real64 split=train limit=1297 seed=2 \
#       views=1,1,2,5,10 shapes=${real_chairs} shapes_ratio=0.67 resolution=64 workers=2
# The learning rate follows a cosine over max_epochs: keep max_epochs within max_time on the machine at hand
# (811 steps an epoch at batch 8; 4 epochs took 42 minutes on a 2-core Zen 4, 1.3 steps a second).
# ModelNet is for research use only (Princeton's terms): weights trained on it are too (see the model card).
defaults:
  - completion_real64
  - _self_

init_weights: objmap/weights/completion_real64.pt
data:
  cache_shapes: 1297
model:
  lr_net: 3.0e-4
trainer:
  max_epochs: 4
  check_val_every_n_epoch: 1
  max_time: "00:01:05:00"
