_target_: lightning.Trainer
accelerator: auto   # CUDA when present, else CPU
devices: 1
max_epochs: 20
log_every_n_steps: 10
check_val_every_n_epoch: 5
default_root_dir: ${run_dir}
enable_progress_bar: true
fast_dev_run: false
