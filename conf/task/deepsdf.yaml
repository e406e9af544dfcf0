# @package _global_
# F0, the DeepSDF shape prior (auto-decoder with a latent table, clamped L1 + code regulariser):
#   python train.py task=deepsdf            (python train.py experiment=deepsdf_ship for the shipped weights)
# Needs the deepsdf caches: python -m objmap.data.prepare task=deepsdf out=${cache_root} split=train|val
defaults:
  - override /data: deepsdf
  - override /model: deepsdf
trainer:
  max_epochs: 100
  check_val_every_n_epoch: 10
  precision: bf16-mixed   # CPU autocast to bfloat16: ~3.5x the float32 throughput (bench/bench_deepsdf.py)
