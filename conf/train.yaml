# python train.py task=NAME [key=value ...]
# One config group per concern (data, model, trainer, logger); a task picks the data and model it trains.
defaults:
  - data: null
  - model: null
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - task: render_fit
  - _self_
  - experiment: null     # last: an experiment's settings win over this file's (e.g. init_weights)

seed: 0
cache_root: ${oc.env:OBJMAP_CACHE,.cache/objmap}   # training-set caches (python -m objmap.data.prepare out=...)
ckpt_path: null          # resume from a checkpoint
init_weights: null       # fine-tune: start the task's network from a weights file or checkpoint (shipped: the shipped file)
validate_only: false     # true: only the validation of the starting weights (init_weights or ckpt_path), no training
run_dir: ${hydra:runtime.output_dir}

hydra:
  run:
    dir: outputs/train/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false

task_name: ${hydra:runtime.choices.task}
