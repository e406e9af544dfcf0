_target_: lightning.Trainer
accelerator: auto   # CUDA when present, else CPU
devices: 1
num_nodes: 1
strategy: auto      # ddp for several processes: trainer.strategy=ddp trainer.devices=2 (CPU works)
precision: 32-true  # auto: bf16-mixed where bf16 is native (3.6x faster MLPs), else 32-true (emulated bf16 is ~5x slower)
max_epochs: 20
max_steps: -1        # > 0 stops after that many optimiser steps (before max_epochs)
max_time: null      # e.g. "00:00:40:00" stops a run after 40 minutes (checkpoint kept)
log_every_n_steps: 10
check_val_every_n_epoch: 5
limit_train_batches: null  # a fraction or a count of the batches of each epoch (null: all)
limit_val_batches: null    # 0 skips validation
gradient_clip_val: null
default_root_dir: ${run_dir}
enable_progress_bar: true
fast_dev_run: false
