# Checkpoints every epoch (last.ckpt always) so an interrupted run resumes with ckpt_path=<run_dir>/checkpoints/last.ckpt.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  save_last: true
  every_n_epochs: 1
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
