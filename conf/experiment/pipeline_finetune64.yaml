# @package _global_
# The object branch fine-tuned end to end at 64^3, from the default profile's F1 (issue 13):
#   OMP_NUM_THREADS=1 python train.py experiment=pipeline_finetune64
# F1 starts from objmap/weights/completion_clean64.pt (the F1 of infer.py's default profile, clean64; its network
# config below is that file's), F_n and F0 are the shipped ones, both frozen (train_nocs=false: the second
# fine-tune found the occupancy loss pulls F_n's pose away). F1 learns from volumes fused through the mapper's own
# fusion (interpolation=nearest, the mapper's mapper.fusion_interpolation) with the poses estimated by NocsInit
# and the coarse solve, over snippets of 1-10 frames of a moving chair (120 training chairs x 2 snippets, 10
# validation chairs), cached in ${cache_root}/pipeline (built first when missing, ~8 s a shape on one core, or
# beforehand with python -m objmap.data.prepare task=pipeline out=${cache_root} split=train|val limit=120|10
# frames=10). The exported F1 (python -m objmap.training.export ckpt=... net=completion) maps with
# python infer.py mapper.weights.completion=<file>.
defaults:
  - override /task: pipeline
init_weights: completion_clean64.pt
data:
  cache_shapes: 120
  val_cache_shapes: 10
  batch_size: 2
  cache_settings:
    frames: 10
model:
  net:
    resolution: 64
    context_channels: [128]
    mirror_input: true
  interpolation: nearest
  train_nocs: false
  lr_net: 1.0e-4
  estimator:
    coarse_iters: 2
trainer:
  max_epochs: 3            # 120 steps an epoch
  check_val_every_n_epoch: 1
  max_time: "00:01:20:00"
