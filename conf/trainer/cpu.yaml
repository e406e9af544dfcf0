_target_: lightning.Trainer
accelerator: auto   # CUDA when present, else CPU
devices: 1
num_nodes: 1
strategy: auto      # ddp for several processes: trainer.strategy=ddp trainer.devices=2 (CPU works)
precision: 32-true  # bf16-mixed: autocast (3.6x faster MLPs on this CPU)
max_epochs: 20
max_time: null      # e.g. "00:00:40:00" stops a run after 40 minutes (checkpoint kept)
log_every_n_steps: 10
check_val_every_n_epoch: 5
gradient_clip_val: null
default_root_dir: ${run_dir}
enable_progress_bar: true
fast_dev_run: false
