# python train.py task=NAME [key=value ...]
# One config group per concern (data, model, trainer, logger); a task picks the data and model it trains.
defaults:
  - data: null
  - model: null
  - trainer: cpu
  - logger: tensorboard
  - task: render_fit
  - experiment: null
  - _self_

seed: 0
ckpt_path: null          # resume from a checkpoint
run_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/train/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

task_name: ${hydra:runtime.choices.task}
