# @package _global_
# F0, the DeepSDF shape prior (auto-decoder with a latent table, clamped L1 + code regulariser):
#   python train.py task=deepsdf            (python train.py experiment=deepsdf_ship for the shipped weights)
# Reads the deepsdf caches (conf/data/deepsdf.yaml), built before training when missing (data.build_missing=false: not)
defaults:
  - override /data: deepsdf
  - override /model: deepsdf
trainer:
  max_epochs: 100
  check_val_every_n_epoch: 10
  precision: auto   # bf16-mixed where bf16 is native (3.6x the float32 throughput there, bench/bench_deepsdf.py), else 32-true (emulated bf16 is ~5x slower)
